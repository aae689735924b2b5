"""When a run has converged: the one rule ``swarm run`` and ``swarm sim`` share.

A run has converged when, for ``run.settle_s`` on end, every tracked robot has been within
``run.tolerance`` (a distance, in units of Q) of the point its law drives it to: its cell
centroid for the mixing and Voronoi laws, one Newton step of its pair potentials for the
potential field (``agent.control.Control.residual``). Each robot measures that distance in its
own control step, from the neighbours it actually heard, and reports it, so a range-limited
robot is judged against its own law and not against a full-knowledge one it cannot know.

Unlike a speed threshold, this does not depend on the gain: a slow robot far from its centroid
is not converged, and a robot that oscillates about its target never is.
"""

from __future__ import annotations

from collections.abc import Mapping


class Convergence:
    def __init__(self, tolerance: float, settle_s: float):
        self.tolerance, self.settle_s = tolerance, settle_s
        self._since: float | None = None  # since when every residual has been within tolerance
        self.t_converged: float | None = None

    def update(self, t: float, residuals: Mapping[int, float]) -> bool:
        """Take the robots' residuals at time ``t``; True once converged (NaN: not measured yet)."""
        # every residual, NaN ones included (max() of a list holding NaN depends on its order)
        if not residuals or not all(r <= self.tolerance for r in residuals.values()):
            self._since = None
            return False
        if self._since is None:
            self._since = t
        if t - self._since < self.settle_s - 1e-9:
            return False
        if self.t_converged is None:
            self.t_converged = t
        return True
