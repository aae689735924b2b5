"""What a supervisor records at each sample, the same for both backends (the emulator's
supervisor process and the simulator's stand-in for it)."""

from __future__ import annotations

import math
import sys
import traceback
from collections.abc import Callable

import numpy as np

from swarm_emulator.agent import dynamics, voronoi
from swarm_emulator.agent.density import Grid
from swarm_emulator.supervisor.contacts import Contacts
from swarm_emulator.supervisor.records import RunRecords, cell_strips

DRAW_EVERY_S = 0.5  # the tessellation and the links are for the viewer: twice a second is plenty
# Links are drawn only up to this many: a full topology of 100 robots has 9900, which is a grey
# square in the viewer and most of a sample's time; neighbour sets stay in trajectories.csv.
MAX_LINKS = 4000


class Sampler:
    """H_alpha of the alive robots' true positions (``cost``: the law's own, see
    ``agent.laws.scenario_cost``), the fastest one's speed since the previous sample, the
    largest residual, the neighbour sets and the merged counters, into the run's records.

    A cost that raises is NaN at that sample, its first traceback on stderr (a user's law
    must not bring the supervisor down); ``any_residual`` tells whether any robot ever
    reported a residual (a law without one never converges)."""

    def __init__(self, cost: Callable[[np.ndarray, Grid], float], grid: Grid, records: RunRecords,
                 radius: float = 0.0, collided: Callable | None = None, look_ahead: float = 0.0):
        """``radius``: the robots' (``swarm.radius``); ``collided(t, i, j, depth, where)``: told
        each collision as it starts (``supervisor.contacts``); ``look_ahead``: unicycles' (their
        bodies are that far behind their positions, ``agent.dynamics``), 0 for points."""
        self.cost, self.grid, self.records = cost, grid, records
        self.look_ahead = look_ahead
        self.contacts = Contacts(radius, collided or (lambda *_: None))
        self.cost_failed = False
        self.any_residual = False
        self.H_initial = self.H = math.nan
        self._prev: dict[int, tuple[float, np.ndarray]] = {}  # id -> when, where
        self._next_draw = -math.inf

    def sample(self, t: float, positions: dict[int, np.ndarray], residuals: dict[int, float],
               neighbors: dict[int, list[int] | np.ndarray], counters: dict,
               stamps: dict[int, float] | None = None,
               reports: dict[int, dict[str, float]] | None = None,
               headings: dict[int, float] | None = None) -> None:
        """Record the state at ``t``. ``stamps`` are the times at which the positions held (a
        robot's report is a little older than the sample), ``t`` for every robot if None;
        ``reports``: each robot's latest figures of its law; ``headings``: unicycles'."""
        ids = sorted(positions)
        P = np.array([positions[i] for i in ids]).reshape(-1, 2)
        draw = len(P) > 0 and t >= self._next_draw
        if draw:
            self._next_draw = t + DRAW_EVERY_S
        self.H = self._cost(P)
        # the Voronoi cost's tessellation, kept by voronoi.tessellate, serves the drawing too
        cells = cell_strips(voronoi.tessellate(P)) if draw else None
        if math.isnan(self.H_initial):
            self.H_initial = self.H
        stamps = stamps or {}
        when = [stamps.get(i, t) for i in ids]
        prev = [self._prev.get(i) for i in ids]
        moved = [k for k, b in enumerate(prev) if b is not None and when[k] > b[0]]
        speed = 0.0
        if moved:
            # over the swarm at once; the distance by the dot product np.linalg.norm takes
            # (vecdot), so each robot's speed is the one norm() of its step gives
            d = P[moved] - np.array([prev[k][1] for k in moved]).reshape(-1, 2)
            dt = np.array([when[k] - prev[k][0] for k in moved])
            speed = float((np.sqrt(np.vecdot(d, d)) / dt).max())
        self._prev.update(zip(ids, zip(when, np.asarray(P, float))))
        measured = [r for r in residuals.values() if r == r]  # NaN: no residual (yet)
        worst = max(measured, default=math.nan)  # max() over NaN would depend on their order
        self.any_residual = self.any_residual or bool(measured)
        bodies = np.asarray(P, float)
        if self.look_ahead and headings is not None:
            bodies = dynamics.centres(bodies, np.array([headings[i] for i in ids], float), self.look_ahead)
        closest = self.contacts.sample(t, ids, bodies)
        self.records.sample(t, positions, self.H, speed, neighbors,
                            residual=worst, counters=counters,
                            contacts={"min_distance": closest, "collisions": self.contacts.collisions},
                            cells=cells, edges=self._links(ids, positions, neighbors) if draw else None,
                            points=np.asarray(P, float) if list(positions) == ids else None,
                            reports=reports, headings=headings)

    def _cost(self, P: np.ndarray) -> float:
        if len(P) == 0:
            return math.nan
        try:
            return float(self.cost(P, self.grid))
        except Exception:  # a user's cost: this sample has no H, the run goes on
            if not self.cost_failed:
                self.cost_failed = True
                print(f"the law's cost raised (H_alpha is NaN where it does):\n"
                      f"{traceback.format_exc().rstrip()}", file=sys.stderr, flush=True)
            return math.nan

    def convergence_note(self, converged: bool) -> str | None:
        """Why a run that did not converge never could, if that is so (else None)."""
        if converged or self.any_residual:
            return None
        return ("no robot reported a residual (its law returns NaN: it has no target point), "
                "so the run cannot be called converged")

    @staticmethod
    def _links(ids: list[int], positions: dict, neighbors: dict[int, list[int] | np.ndarray]
               ) -> np.ndarray | None:
        """The (i, j) pairs of robots in ``positions`` that i used, as an (m, 2) array; None
        beyond MAX_LINKS."""
        counts = [len(neighbors[i]) for i in ids]
        if sum(counts) > MAX_LINKS:
            return None
        if not ids:
            return np.zeros((0, 2), np.int64)
        src = np.repeat(np.asarray(ids, np.int64), counts)
        dst = np.concatenate([np.asarray(neighbors[i], np.int64).reshape(-1) for i in ids])
        alive = np.zeros(max(ids[-1], int(dst.max(initial=0))) + 1, bool)
        alive[ids] = True
        keep = alive[dst]
        return np.column_stack([src[keep], dst[keep]])
