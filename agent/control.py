"""One robot's control and everyone's, from the deployment mathematics of Schwager, Slotine
and Rus.

A law (``Law``) picks its mathematics: the mixing function g_alpha and the moments of its
weights on a grid (``agent.mixing``), exact Voronoi polygons for alpha = -inf
(``agent.voronoi``), or the potential field (8)-(10), which needs no integral at all
(``agent.potential``). From a robot's cell mass M_i and first moment F_i, the gradient
controller (4) is u_i = k (F_i - M_i p_i) = -k dH/dp_i (``step = "lloyd"``: k (F_i / M_i -
p_i), towards the centroid). How that velocity moves the robot is ``agent.dynamics``.

The same functions serve a robot process (``robot_control``: its own state and the neighbours it
heard from), the supervisor and the reference simulator (``cost``, ``all_controls``).
"""

from __future__ import annotations

import ctypes
import functools
import math
from dataclasses import dataclass

import numpy as np

from swarm_emulator.agent.density import Grid
from swarm_emulator.agent.dynamics import initial_headings
from swarm_emulator.agent.mixing import live_tiles, mixing_cost, mixing_moments, own_moments_minus_one
from swarm_emulator.agent.potential import potential, potential_cost, potential_velocity
from swarm_emulator.agent.settings import LawName, StepName
from swarm_emulator.agent.voronoi import cell_mass_first, cell_vertices, voronoi_cost, voronoi_integrals


@dataclass(frozen=True, slots=True)
class Law:
    """What a robot needs to know to compute its control."""

    kind: LawName = "mixing"
    alpha: float = -1.0
    gain: float = 1.0
    step: StepName = "gradient"
    max_speed: float = math.inf
    prior_w: float | None = None

    @property
    def voronoi(self) -> bool:
        return self.kind == "voronoi" or (self.kind == "mixing" and self.alpha == -math.inf)


def law_from_config(control) -> Law:
    """The law of a ``[control]`` section (``agent.settings.ControlConfig``)."""
    return Law(control.law, control.effective_alpha, control.gain, control.step, control.max_speed,
               control.prior_w)


# How far towards the point its law drives it to a robot may go in one step, as a fraction of
# the distance. A coverage robot's point is its cell centroid, and going all the way is Lloyd's
# algorithm, which converges. A potential-field robot's point is one Newton step for the summed
# stiffness of its pair potentials, and both robots of a pair move, so half of it is a whole
# Newton step on their distance. Capping the Euler step there keeps it from overshooting
# whatever gain x dt and however many neighbours.
REACH = {"coverage": 1.0, "potential": 0.5}


@dataclass(frozen=True, slots=True)
class Control:
    """One robot's control ``u``, its cell (mass, centroid; NaN for potential), how far it is
    from the point its law drives it to (``residual``, units of Q: the convergence measure) and
    the longest step that cannot overshoot that point (``reach``)."""

    u: np.ndarray
    mass: float
    centroid: np.ndarray
    residual: float
    reach: float


def tune_allocator() -> None:
    """Keep numpy's temporaries on the heap instead of fresh mmap pages.

    A control step allocates (n_neighbours + 1) x cells arrays of ~1 MB; glibc serves those with
    mmap and every step then pays page faults: measured 1.08 ms -> 0.29 ms per step (10
    neighbours, 100^2 cells) with the thresholds raised. Processes that loop call this once.
    """
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:  # not glibc: nothing to tune
        return
    m_trim_threshold, m_mmap_threshold = -1, -3
    libc.mallopt(m_mmap_threshold, 64 << 20)
    libc.mallopt(m_trim_threshold, 128 << 20)


# ---- one robot's control, and everyone's ----------------------------------------------------


def _finish(law: Law, p: np.ndarray, mass: float, first: np.ndarray | tuple[float, float]
            ) -> Control:
    # in plain floats with numpy's arithmetic (a robot's every tick), the residual as
    # np.linalg.norm takes it: the square root of the dot product
    (px, py), (fx, fy) = p.tolist(), first.tolist() if type(first) is np.ndarray else first
    cx, cy = (fx / mass, fy / mass) if mass > 0 else (px, py)
    if law.step == "lloyd":
        u = np.array([law.gain * (cx - px), law.gain * (cy - py)])
    else:
        u = np.array([law.gain * (fx - mass * px), law.gain * (fy - mass * py)])
    d = np.array([cx - px, cy - py])
    residual = math.sqrt(d.dot(d))
    return Control(u, float(mass), np.array([cx, cy]), residual, REACH["coverage"] * residual)


def _finish_all(law: Law, P: np.ndarray, mass: np.ndarray, first: np.ndarray) -> list[Control]:
    """:func:`_finish` of every robot, in numpy over the swarm with the same arithmetic per
    element; the residual by the dot product that np.linalg.norm takes (``vecdot``: summing the
    squares instead differs in the last bit for ~8 % of vectors), so each Control is _finish's."""
    with np.errstate(divide="ignore", invalid="ignore"):
        centroid = np.where(mass[:, None] > 0, first / mass[:, None], P)
    if law.step == "lloyd":
        u = law.gain * (centroid - P)
    else:
        u = law.gain * (first - mass[:, None] * P)
    d = centroid - P
    residual = np.sqrt(np.vecdot(d, d))
    reach = REACH["coverage"] * residual
    return [Control(*c) for c in zip(u, mass.tolist(), centroid, residual.tolist(), reach.tolist())]


def _potential_control(law: Law, p: np.ndarray, others: np.ndarray) -> Control:
    v, stiffness = potential(p, others)
    residual = float(np.linalg.norm(v)) / stiffness if stiffness > 0 else 0.0
    nan = np.full(2, np.nan)
    return Control(law.gain * v, math.nan, nan, residual, REACH["potential"] * residual)


def robot_control(own: np.ndarray, neighbours: np.ndarray, law: Law, grid: Grid,
                  before: int = 0) -> Control:
    """The control of one robot from its own position and the positions it knows of others.

    This is what each robot process calls: with all other robots as ``neighbours`` it is the
    paper's controller (4); with fewer it is Remark 3's first approximation. ``before``: how
    many of the first ``neighbours`` have lower ids than this robot; only the Voronoi law uses
    it, to split a cell with a robot at the same position as :func:`voronoi_cells` does.
    """
    own = np.asarray(own, float)
    neighbours = np.asarray(neighbours, float).reshape(-1, 2)
    if law.kind == "potential":
        return _potential_control(law, own, neighbours)
    if law.voronoi:
        mass, fx, fy = cell_mass_first(cell_vertices(own, neighbours, before), grid.density)
        return _finish(law, own, mass, (fx, fy))
    P = np.vstack([own, neighbours])
    if law.alpha == -1.0:
        return _finish(law, own, *own_moments_minus_one(P, grid, law.prior_w))
    cells = grid.cells(live_tiles(P, grid, law.alpha, law.prior_w))
    mass, first = mixing_moments(P, grid.x[cells], grid.y[cells], grid.weights[cells],
                                 law.alpha, 0, law.prior_w)
    return _finish(law, own, mass, first)


def _moments(P: np.ndarray, law: Law, grid: Grid) -> tuple[np.ndarray, np.ndarray]:
    """Every robot's cell mass (n,) and first moment (n, 2) with full knowledge: exact cells for
    Voronoi, one shared pass over the grid for the mixing law."""
    if law.voronoi:
        mass, first, _ = voronoi_integrals(P, grid.density)
        return mass, first
    return mixing_moments(P, grid.x, grid.y, grid.weights, law.alpha, slice(None), law.prior_w)


def _potential_velocities(P: np.ndarray) -> np.ndarray:
    return np.array([potential_velocity(P[i], np.delete(P, i, axis=0)) for i in range(len(P))])


def full_knowledge_controls(P: np.ndarray, law: Law, grid: Grid) -> list[Control]:
    """Every robot's :class:`Control` when each knows every other (the paper's controller)."""
    P = np.asarray(P, float)
    if law.kind == "potential":
        return [_potential_control(law, P[i], np.delete(P, i, axis=0)) for i in range(len(P))]
    mass, first = _moments(P, law, grid)
    return _finish_all(law, P.reshape(-1, 2), mass, first)


def all_controls(P: np.ndarray, law: Law, grid: Grid) -> np.ndarray:
    """Every robot's control u with full knowledge (n, 2)."""
    return np.array([c.u for c in full_knowledge_controls(P, law, grid)]).reshape(-1, 2)


def cost(P: np.ndarray, law: Law, grid: Grid) -> float:
    """The cost the law descends: H_pot, H_V on polygons, or H_alpha on the grid (NaN for no
    robots at all)."""
    if len(P) == 0:
        return math.nan
    if law.kind == "potential":
        return potential_cost(P)
    if law.voronoi:
        return voronoi_cost(P, grid.density)
    return mixing_cost(P, grid, law.alpha, law.prior_w)


def gradient(P: np.ndarray, law: Law, grid: Grid) -> np.ndarray:
    """dH/dP (n, 2) of :func:`cost` (for potential: of H_pot, i.e. twice eq. (10))."""
    P = np.asarray(P, float)
    if law.kind == "potential":
        return -2 * _potential_velocities(P)
    mass, first = _moments(P, law, grid)
    return mass[:, None] * P - first


PLACEMENT_TRIES = 1000  # draws for one robot's start clear of the others before giving up


def initial_positions(n: int, seed: int, initial, radius: float = 0.0, look_ahead: float = 0.0) -> np.ndarray:
    """Start positions (n, 2), read-only: "random" in Q, "corner" in [0, 0.25]^2 (both seeded)
    or a list. With bodies (``radius`` > 0) a seeded start keeps them apart: a robot whose draw
    overlaps an earlier one's body draws again from the same stream (points: the draws as they
    come); a ValueError if one finds no room in PLACEMENT_TRIES draws. ``look_ahead``: the
    robots are unicycles whose bodies are that far behind their positions, facing their seeded
    headings (``agent.dynamics``): the bodies are kept apart. Made once per process for a
    scenario: the simulator's n robots each ask for their row."""
    P = _start(n, seed, initial if isinstance(initial, str) else tuple(map(tuple, initial)), radius,
               look_ahead)
    P.flags.writeable = False
    return P


@functools.lru_cache(maxsize=8)
def _start(n: int, seed: int, initial, radius: float, look_ahead: float) -> np.ndarray:
    if not isinstance(initial, str):
        return np.array(initial, float).reshape(n, 2)
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(0,)))
    side = 1.0 if initial == "random" else 0.25
    P = rng.uniform(0.0, side, size=(n, 2))
    if radius > 0:
        behind = np.zeros((n, 2))  # from each position to its body's centre
        if look_ahead:
            h = initial_headings(n, seed)
            behind = -look_ahead * np.column_stack([np.cos(h), np.sin(h)])
        for i in range(1, n):
            for _ in range(PLACEMENT_TRIES):
                if (np.hypot(*(P[:i] + behind[:i] - P[i] - behind[i]).T) >= 2 * radius).all():
                    break
                P[i] = rng.uniform(0.0, side, size=2)
            else:
                raise ValueError(f"swarm.radius: no room for robot {i}'s body in {PLACEMENT_TRIES} draws "
                                 f"(swarm.initial = {initial!r}); use fewer or smaller robots")
    return P
