"""The deployment mathematics of Schwager, Slotine and Rus, as pure numpy functions.

Sensing cost f(p, q) = |q - p|^2 / 2, mixing g_alpha = (sum_j f_j^alpha + w^alpha)^(1/alpha),
cost H_alpha = int_Q g_alpha phi dq, and the gradient controller (4)

    -dH/dp_i = int_Q (f_i / g_alpha)^(alpha - 1) (q - p_i) phi dq = F_i - M_i p_i,

with the cell mass M_i = int w_i phi and first moment F_i = int w_i q phi of the weight
w_i = (f_i / g)^(alpha - 1). The weight is computed in the log domain as
w_i = s_i^((alpha - 1) / alpha), s_i = softmax_i(alpha log f), so zeros of f, large |alpha| and
the limits come out exactly (w_i = 1 where f_i = 0 and 0 for the others, for alpha < 0).

alpha = -inf (Voronoi, Cortes et al.) is computed on exact polygons: each cell is Q clipped by
bisector half-planes; for uniform phi its mass, centroid and second moment are closed-form
polygon moments, otherwise a Gauss rule on the polygon. A robot clips its one cell in plain
floats (``voronoi_cell``); H_V, the drawing and the full-knowledge reference take every cell at
once in numpy (``tessellate``, ``cells_integrals``), the same cells to rounding. The potential field (8)-(10) needs no
integral at all.

The same functions serve a robot process (``robot_control``: its own state and the neighbours it
heard from), the supervisor and the reference simulator (``cost``, ``all_controls``).
"""

from __future__ import annotations

import ctypes
import math
from dataclasses import dataclass

import numpy as np

from swarm_emulator.agent.density import Density, Grid, polygon_rule
from swarm_emulator.agent.settings import LawName, StepName

UNIT_SQUARE = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
REFERENCE_TRIANGLE = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])

# Tiles whose weight is provably below this everywhere are skipped by a robot (see live_tiles).
WEIGHT_EPS = 1e-6
# Robots whose squared distance is below this stand at one point: no bisector (its square
# underflows), so they split a cell by id (see the Voronoi section). Any larger distance has a
# bisector good to the rounding of the coordinates, and a threshold at a distance a bisector
# still resolves would leave slivers that belong to no one: two robots 1e-13 apart, each near
# a third robot, split along one line but bound their cells by two different bisectors.
COINCIDENT = 1e-300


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


# ---- the mixing function ----------------------------------------------------------------


def _log_terms(f: np.ndarray, alpha: float, prior_w: float | None) -> tuple[np.ndarray, np.ndarray]:
    """x = alpha log f (rows: robots, then the prior) with the f = 0 points resolved, and a mask
    of the points where some f_j = 0 for alpha < 0 (there g = 0 and those robots share the point)."""
    with np.errstate(divide="ignore"):
        x = alpha * np.log(f)
    if prior_w is not None:
        x = np.vstack([x, np.full((1, x.shape[1]), alpha * math.log(prior_w))])
    hot = np.isposinf(x).any(axis=0)
    if hot.any():
        x[:, hot] = np.where(np.isposinf(x[:, hot]), 0.0, -np.inf)
    return x, hot


def _logsumexp(x: np.ndarray) -> np.ndarray:
    m = x.max(axis=0)
    m = np.where(np.isfinite(m), m, 0.0)
    with np.errstate(divide="ignore"):
        return m + np.log(np.exp(x - m).sum(axis=0))


def mixing(f: np.ndarray, alpha: float, prior_w: float | None = None) -> np.ndarray:
    """g_alpha of the columns of ``f`` (n, m): (sum_j f_j^alpha + w^alpha)^(1/alpha); min at -inf."""
    f = np.asarray(f, dtype=float)
    if f.ndim == 1:
        f = f[:, None]
    if alpha == -math.inf:
        g = f.min(axis=0)
        return g if prior_w is None else np.minimum(g, prior_w)
    if alpha == -1.0:  # 1 / sum_j f_j^-1, with 1 / inf = 0 where some f_j = 0
        with np.errstate(divide="ignore"):
            total = (1.0 / f).sum(axis=0) + (0.0 if prior_w is None else 1.0 / prior_w)
        return 1.0 / total
    x, hot = _log_terms(f, alpha, prior_w)
    with np.errstate(over="ignore"):
        g = np.exp(_logsumexp(x) / alpha)
    return np.where(hot, 0.0, g)


def _weights_minus_one(f: np.ndarray, rows, prior_w: float | None) -> np.ndarray:
    """alpha = -1 (minimum variance): w_i = s_i^2 with s_i = f_i^-1 / sum_j f_j^-1.

    Reciprocals instead of logarithms and exponentials: three times faster, and exact in
    floating point because f <= 1 on Q cannot overflow its reciprocal except at f = 0."""
    with np.errstate(divide="ignore"):
        inv = 1.0 / f
    total = inv.sum(axis=0)
    if prior_w is not None:
        total = total + 1.0 / prior_w
    hot = np.isinf(total)
    with np.errstate(invalid="ignore"):
        s = inv[rows] / total
    if hot.any():
        zero = f[:, hot] == 0
        s[..., hot] = zero[rows] / zero.sum(axis=0)
    return s * s


def mixing_weights(f: np.ndarray, alpha: float, rows, prior_w: float | None = None) -> np.ndarray:
    """(f_i / g_alpha)^(alpha - 1) for the robots ``rows`` of ``f`` (n, m), in the log domain."""
    f = np.asarray(f, dtype=float)
    if alpha == -1.0:
        return _weights_minus_one(f, rows, prior_w)
    if alpha == 1.0:  # g is the sum of the f_j: every weight is exactly 1
        return np.ones_like(f[rows])
    x, hot = _log_terms(f, alpha, prior_w)
    log_s = x[: len(f)][rows] - _logsumexp(x)  # the prior's row is not a robot's
    with np.errstate(over="ignore", invalid="ignore"):
        w = np.exp((alpha - 1.0) / alpha * log_s)
    if alpha > 0:
        # where f_i = 0: for alpha > 1 the weight tends to 0; for 0 < alpha < 1 it is infinite,
        # but its integrand w_i (q - p_i) tends to 0, which is what the integrals need
        w = np.where(f[rows] == 0, 0.0, w)
    return w


def _sq_dist(x: np.ndarray, y: np.ndarray, P: np.ndarray) -> np.ndarray:
    """|q - p_j|^2 for every robot j (rows) and point q = (x, y) (columns).

    Takes contiguous coordinate arrays: broadcasting over a strided (m, 2) view is 20x slower."""
    dx = x[None, :] - P[:, 0, None]
    dx *= dx
    dy = y[None, :] - P[:, 1, None]
    dy *= dy
    dx += dy
    return dx


def own_moments_minus_one(P: np.ndarray, grid: Grid, prior_w: float | None) -> tuple[float, np.ndarray]:
    """Mass and first moment of robot 0's alpha = -1 weight, in float32 with fused passes.

    This is a robot's whole step at alpha = -1, where no tile can be culled. The 1/2 of f
    cancels in s_0 = f_0^-1 / sum_j f_j^-1, so reciprocals of squared distances are summed in
    place; float32 halves the memory traffic (3x faster at 10 robots on 100^2: 0.34 -> 0.10
    ms). The sums are of positive terms, so M and F carry a relative error of about 1e-6; u =
    k (F - M p) cancels near the centroid, and over 200 random layouts of 2 to 30 robots it
    differed from the float64 computation by at most 2.5e-5 of |u| (``tests/test_logic.py``
    bounds it), far below what the network model changes.
    """
    x, y, w = grid.as_float32()
    Q = P.astype(np.float32)
    d2 = x[None, :] - Q[:, 0, None]
    d2 *= d2
    dy = y[None, :] - Q[:, 1, None]
    dy *= dy
    d2 += dy
    with np.errstate(divide="ignore", invalid="ignore"):
        np.reciprocal(d2, out=d2)
        total = d2.sum(axis=0)
        if prior_w is not None:
            total += np.float32(0.5 / prior_w)
        s = d2[0] / total
    hot = np.isinf(total)
    if hot.any():  # some robot stands on a quadrature point: it alone (or they) weigh there
        s[hot] = np.isinf(d2[0, hot]) / np.isinf(d2[:, hot]).sum(axis=0)
    s *= s
    s *= w
    return float(s.sum(dtype=np.float64)), np.array([s @ x, s @ y], dtype=float)


def mixing_moments(P, x, y, weights, alpha, rows, prior_w=None):
    """Mass M_i and first moment F_i of the weight of robots ``rows`` over the quadrature
    points (x, y) with the given weights."""
    w = mixing_weights(0.5 * _sq_dist(x, y, P), alpha, rows, prior_w) * weights
    return w.sum(axis=-1), np.stack([w @ x, w @ y], axis=-1)


def mixing_cost(P: np.ndarray, grid: Grid, alpha: float, prior_w: float | None = None) -> float:
    """H_alpha on the grid quadrature."""
    f = 0.5 * _sq_dist(grid.x, grid.y, np.asarray(P, float))
    return float(mixing(f, alpha, prior_w) @ grid.weights)


def live_tiles(P: np.ndarray, grid: Grid, alpha: float, prior_w: float | None) -> np.ndarray:
    """Tiles of the grid where robot 0's weight can exceed WEIGHT_EPS.

    For alpha < 0, g <= f_j for every j (and <= w), so w_0 = (f_0/g)^(alpha-1) <= (f_j/f_0)^(1-alpha).
    On a tile, f_j <= its largest value (at a corner) and f_0 >= its smallest (distance to the
    box), which bounds w_0 from above; a tile whose bound is below WEIGHT_EPS is skipped, and the
    skipped part of M_0 is below WEIGHT_EPS times its phi-mass.
    """
    all_tiles = np.arange(len(grid.lo))
    if alpha >= 0:
        return all_tiles  # the weight is not localised: alpha >= 1 is consensus
    # Some corner of a tile is at least half its diagonal from any p_j, and f_0 <= 1 on Q, so the
    # ratio below is at least f(half diagonal) (or w); if even that cannot push the bound under
    # WEIGHT_EPS (alpha = -1 at 10 x 10-cell tiles of 100^2), no tile can be culled.
    lowest = 0.5 * grid.min_half_diagonal ** 2
    if prior_w is not None:
        lowest = min(lowest, prior_w)
    if lowest ** (1.0 - alpha) >= WEIGHT_EPS:
        return all_tiles
    near = np.clip(P[0], grid.lo, grid.hi)
    f0_min = 0.5 * ((near - P[0]) ** 2).sum(axis=1)
    fj_max = 0.5 * ((grid.corners[None] - P[1:, None, None, :]) ** 2).sum(axis=3).max(axis=2)
    ratio = fj_max.min(axis=0) if len(P) > 1 else np.full(len(all_tiles), np.inf)
    if prior_w is not None:
        ratio = np.minimum(ratio, prior_w)
    with np.errstate(divide="ignore", invalid="ignore"):
        bound = (ratio / f0_min) ** (1.0 - alpha)
    return all_tiles[~(bound < WEIGHT_EPS)]


# ---- Voronoi cells on polygons -------------------------------------------------------------
#
# Ties: robots closer than COINCIDENT (squared distance) have no usable bisector. They split the
# cell they share as if each stood an infinitesimal step above the one with the next lower id:
# along the horizontal line through their point, the lowest id takes the part below it, the
# highest the part above, and any between them the line itself (a cell of zero area: a segment
# of that line, or no vertex at all when rounding puts every vertex off the line). So the
# cells still tile Q, H_V is what it would be for one robot there, and two twins are driven
# apart instead of staying together. A robot's own step gets the same cell when it is told
# which of its neighbours have lower ids (``before``).


def clip_halfplane(poly: list[tuple[float, float]], ax: float, ay: float, b: float
                   ) -> list[tuple[float, float]]:
    """The part of convex polygon ``poly`` where (ax, ay) . q <= b (Sutherland-Hodgman, one
    edge). Plain floats: a cell has a handful of vertices, where numpy's per-call cost would
    be most of the work."""
    s = [ax * x + ay * y - b for x, y in poly]
    if all(v <= 0 for v in s):
        return poly
    out = []
    n = len(poly)
    for k in range(n):
        sp, sq = s[k], s[(k + 1) % n]
        if sp <= 0:
            out.append(poly[k])
        if (sp <= 0) != (sq <= 0):
            (x0, y0), (x1, y1) = poly[k], poly[(k + 1) % n]
            f = sp / (sp - sq)
            out.append((x0 + f * (x1 - x0), y0 + f * (y1 - y0)))
    return out


def voronoi_cell(p: np.ndarray, others: np.ndarray, before: int = 0) -> np.ndarray:
    """The Voronoi cell of ``p`` among ``others``, clipped to Q, as polygon vertices (k, 2).

    Neighbours are clipped nearest first, and the loop stops at the first one farther than
    twice the cell's farthest vertex from ``p`` (the radius of security of Cortes, Martinez and
    Bullo): its bisector, and every farther one, lies beyond the cell. So a cell costs its few
    Voronoi neighbours, not the whole swarm, and the result is exact.

    The first ``before`` rows of ``others`` are the robots with lower ids than ``p``'s; only a
    robot at the same position (within COINCIDENT) needs to know, to split the cell they share
    (see the rule above: with ``before`` = 0, ``p`` takes the part below the line)."""
    px, py = float(p[0]), float(p[1])
    others = np.asarray(others, float).reshape(-1, 2)
    a = others - (px, py)
    d2 = (a * a).sum(axis=1)
    poly = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)]
    reach2 = max((x - px) ** 2 + (y - py) ** 2 for x, y in poly)
    for j in np.argsort(d2, kind="stable").tolist():
        dj = d2.item(j)  # item(): the same float as float(d2[j]), without a numpy scalar
        if dj < COINCIDENT:  # a twin: the half-plane y >= py if it has the lower id, else y <= py
            clipped = clip_halfplane(poly, 0.0, -1.0, -py) if j < before else \
                clip_halfplane(poly, 0.0, 1.0, py)
        elif dj > 4.0 * reach2:
            break
        else:
            ax, ay = a.item(j, 0), a.item(j, 1)
            clipped = clip_halfplane(poly, ax, ay, ax * px + ay * py + 0.5 * dj)
        if clipped is not poly:
            poly = clipped
            if not poly:
                break
            reach2 = max((x - px) ** 2 + (y - py) ** 2 for x, y in poly)
    return np.array(poly, float).reshape(-1, 2)


@dataclass(frozen=True, slots=True)
class Cells:
    """Convex polygons stored padded: cell i is (x[i, :count[i]], y[i, :count[i]])."""

    x: np.ndarray
    y: np.ndarray
    count: np.ndarray

    def polygons(self) -> list[np.ndarray]:
        """The cells as :func:`voronoi_cell` gives them: vertex arrays (k, 2)."""
        return [np.column_stack([self.x[i, :k], self.y[i, :k]]) for i, k in enumerate(self.count.tolist())]

    def reach2(self, P: np.ndarray) -> np.ndarray:
        """Squared distance from each robot P[i] to cell i's farthest vertex (-inf: no vertex)."""
        r2 = (self.x - P[:, :1]) ** 2 + (self.y - P[:, 1:]) ** 2
        return np.where(np.arange(self.x.shape[1]) < self.count[:, None], r2, -np.inf).max(axis=1)

    def next_index(self) -> np.ndarray:
        """For every slot k, the slot of the vertex after it (k + 1, or 0 at the last)."""
        k = np.arange(self.x.shape[1])
        return np.where(k + 1 < self.count[:, None], k + 1, 0)


# voronoi_cells clips every cell by its NEAREST nearest robots first (about the number of
# Voronoi neighbours of a cell), then looks for robots that still cut it among its KNOWN
# nearest; only a cell whose radius of security reaches past those looks at every robot.
NEAREST, KNOWN = 8, 24


def voronoi_cells(P: np.ndarray) -> list[np.ndarray]:
    """All cells of a configuration: the cells of ``voronoi_cell(P[i], np.delete(P, i, axis=0),
    before=i)`` for every i, computed for all at once in numpy (see :func:`tessellate`), so
    coincident robots split their cell by index as described above."""
    return tessellate(P).polygons()


_last_tessellation: tuple[bytes, Cells] | None = None


def tessellate(P: np.ndarray) -> Cells:
    """:func:`voronoi_cells` as :class:`Cells`, exact, for every cell at once.

    The last configuration's cells are kept (read-only), so the cost a supervisor samples and
    the steps the simulator then gives its robots at the same instant share one tessellation.

    Every cell is Q clipped by the bisectors of its NEAREST nearest robots in distance order,
    as :func:`voronoi_cell` would start. Then, until no cell changes, each open cell is clipped
    by the nearest robot, not clipped by yet, within twice its farthest vertex (the radius of
    security: no other robot can cut it) whose half-plane leaves out one of its vertices. Every
    other robot's half-plane holds the cell already, so the result is the cell, up to rounding
    (the clips are those of voronoi_cell without some that change nothing). Candidates come
    from each cell's KNOWN nearest (one argpartition of the n x n distances, no full sort) and
    from all robots for the few cells whose radius reaches past them. Memory: n^2 floats, fine
    for a few thousand robots. Measured in ``benchmarks/bench_geometry.py``."""
    global _last_tessellation
    P = np.asarray(P, float).reshape(-1, 2)
    key = P.tobytes()
    if _last_tessellation is not None and _last_tessellation[0] == key:
        return _last_tessellation[1]
    cells = _tessellate(P)
    for a in (cells.x, cells.y, cells.count):
        a.flags.writeable = False
    _last_tessellation = key, cells
    return cells


def _tessellate(P: np.ndarray) -> Cells:
    n = len(P)
    x, y = np.ascontiguousarray(P[:, 0]), np.ascontiguousarray(P[:, 1])
    d2 = x[None, :] - x[:, None]  # [i, j]: p_j - p_i, as voronoi_cell's others - p
    d2 *= d2
    dy = y[None, :] - y[:, None]
    dy *= dy
    d2 += dy
    every = np.arange(n)
    d2[every, every] = -1.0  # itself: first in every order, then dropped
    known = min(n - 1, KNOWN)
    near = np.argpartition(d2, known, axis=1)[:, :known + 1] if known < n - 1 else \
        np.broadcast_to(every, (n, n))
    near = np.sort(near, axis=1)  # then by distance, stable: ties go to the lower id
    near = np.take_along_axis(near, np.argsort(np.take_along_axis(d2, near, 1), axis=1,
                                               kind="stable"), 1)[:, 1:]
    room = np.zeros((n, 12))  # vertex slots to spare: a cell gains at most one per clip
    cells = Cells(np.hstack([np.tile([0.0, 1.0, 1.0, 0.0], (n, 1)), room]),
                  np.hstack([np.tile([0.0, 0.0, 1.0, 1.0], (n, 1)), room]), np.full(n, 4, np.intp))
    first = min(known, NEAREST)
    for r in range(first):
        cells = _clip_cells(cells, P, d2, every, near[:, r])
    used = np.zeros(near.shape, bool)
    used[:, :first] = True
    beyond = d2[every, near[:, -1]] if known < n - 1 else np.full(n, np.inf)
    cells, far = _refine(cells, P, d2, every, near, used, beyond)
    if len(far):  # radius past the known nearest: every robot, in distance order
        order = np.argsort(d2[far], axis=1, kind="stable")[:, 1:]
        done = np.where(used[far], near[far], -1)  # the robots each far cell was clipped by
        used = (order[:, :, None] == done[:, None, :]).any(axis=2)
        cells, _ = _refine(cells, P, d2, far, order, used, np.full(len(far), np.inf))
    width = max(int(cells.count.max(initial=0)), 1)
    return Cells(cells.x[:, :width], cells.y[:, :width], cells.count)


def _refine(cells: Cells, P: np.ndarray, d2: np.ndarray, rows: np.ndarray, cand: np.ndarray,
            used: np.ndarray, beyond: np.ndarray) -> tuple[Cells, np.ndarray]:
    """Clip the cells of ``rows`` by the robots ``cand`` (each row's candidates, nearest
    first; ``used``: already clipped by) that cut them, nearest first, until none does.
    ``beyond``: every robot not in a row's candidates is at least that far (squared); returns
    the rows whose radius of security reaches it (still to do with more candidates)."""
    at = np.arange(len(rows))  # positions in rows of the cells still open
    while len(at):
        i = rows[at]
        own = Cells(cells.x[i], cells.y[i], cells.count[i])
        X, Y, valid = own.x, own.y, np.arange(own.x.shape[1]) < own.count[:, None]
        reach4 = 4.0 * own.reach2(P[i])
        c, k = np.nonzero((d2[i[:, None], cand[at]] <= reach4[:, None]) & ~used[at])
        ci, j = i[c], cand[at[c], k]
        ax, ay, b = _halfplanes(P, d2, ci, j)
        cuts = ((ax[:, None] * X[c] + ay[:, None] * Y[c] - b[:, None] > 0) & valid[c]).any(axis=1)
        if not cuts.any():
            break
        c, k = c[cuts], k[cuts]  # nonzero's order is row-major: the first per row is the nearest
        c, first = np.unique(c, return_index=True)
        k = k[first]
        cells = _clip_cells(cells, P, d2, i[c], cand[at[c], k])
        used[at[c], k] = True
        at = at[c]
    reach4 = 4.0 * Cells(cells.x[rows], cells.y[rows], cells.count[rows]).reach2(P[rows])
    return cells, rows[reach4 >= beyond]


def _halfplanes(P: np.ndarray, d2: np.ndarray, i: np.ndarray, j: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(ax, ay, b) of the half-plane robot j leaves robot i: their bisector's, as voronoi_cell
    computes it, or for twins the horizontal line of the tie rule above."""
    px, py, dj = P[i, 0], P[i, 1], d2[i, j]
    ax, ay = P[j, 0] - px, P[j, 1] - py
    b = ax * px + ay * py + 0.5 * dj
    twin = dj < COINCIDENT
    if twin.any():  # y >= py below a lower id (j < i), y <= py below a higher one
        up = np.where(j < i, -1.0, 1.0)
        ax, ay, b = np.where(twin, 0.0, ax), np.where(twin, up, ay), np.where(twin, up * py, b)
    return ax, ay, b


def _clip_cells(cells: Cells, P: np.ndarray, d2: np.ndarray, i: np.ndarray, j: np.ndarray) -> Cells:
    """``cells`` with cell i[k] clipped by robot j[k]'s half-plane, for every k (the i distinct)."""
    ax, ay, b = _halfplanes(P, d2, i, j)
    X, Y, cnt = _clip_padded(cells.x[i], cells.y[i], cells.count[i], ax, ay, b)
    x, y = cells.x, cells.y
    if X.shape[1] > x.shape[1]:  # out of room: double it
        x = np.pad(x, ((0, 0), (0, x.shape[1])))
        y = np.pad(y, ((0, 0), (0, y.shape[1])))
    x[i, :X.shape[1]], y[i, :X.shape[1]], cells.count[i] = X, Y, cnt
    return Cells(x, y, cells.count)


def _clip_padded(X: np.ndarray, Y: np.ndarray, cnt: np.ndarray, ax: np.ndarray, ay: np.ndarray,
                 b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`clip_halfplane` of every padded polygon (row) by its own half-plane, with the same
    arithmetic, so each result is the one the loop over floats gives."""
    cells = Cells(X, Y, cnt)
    width = X.shape[1]
    valid = np.arange(width) < cnt[:, None]
    s = ax[:, None] * X + ay[:, None] * Y - b[:, None]
    nxt = cells.next_index()
    sn = np.take_along_axis(s, nxt, 1)
    inside = (s <= 0) & valid
    cross = ((s <= 0) != (sn <= 0)) & valid
    with np.errstate(divide="ignore", invalid="ignore"):
        f = s / (s - sn)
    emit = inside.astype(np.intp) + cross
    pos = np.cumsum(emit, axis=1) - emit
    new_cnt = emit.sum(axis=1)
    X2, Y2 = np.zeros((len(X), width + 1)), np.zeros((len(X), width + 1))
    r, k = np.nonzero(inside)
    X2[r, pos[r, k]], Y2[r, pos[r, k]] = X[r, k], Y[r, k]
    r, k = np.nonzero(cross)
    kn = nxt[r, k]
    x0, y0, fk = X[r, k], Y[r, k], f[r, k]
    at = pos[r, k] + inside[r, k]
    X2[r, at] = x0 + fk * (X[r, kn] - x0)
    Y2[r, at] = y0 + fk * (Y[r, kn] - y0)
    width2 = max(int(new_cnt.max(initial=0)), 1)
    return X2[:, :width2], Y2[:, :width2], new_cnt


def polygon_moments(poly: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Area, first moment (int q dq) and (int x^2, int y^2) of a polygon, in closed form."""
    if len(poly) < 3:
        return 0.0, np.zeros(2), np.zeros(2)
    x, y = poly[:, 0], poly[:, 1]
    x1, y1 = np.roll(x, -1), np.roll(y, -1)
    cross = x * y1 - x1 * y
    area = cross.sum() / 2
    first = np.array([((x + x1) * cross).sum(), ((y + y1) * cross).sum()]) / 6
    second = np.array([((x * x + x * x1 + x1 * x1) * cross).sum(),
                       ((y * y + y * y1 + y1 * y1) * cross).sum()]) / 12
    return float(area), first, second


def cell_integrals(poly: np.ndarray, p: np.ndarray, density: Density, cost: bool = True
                   ) -> tuple[float, np.ndarray, float]:
    """Mass int phi, first moment int q phi and cost int |q - p|^2 / 2 phi over a cell; the
    cost is NaN, and not integrated, with ``cost = False`` (a robot's step does not use it)."""
    if len(poly) < 3:
        return 0.0, np.zeros(2), 0.0 if cost else math.nan
    if density.uniform:
        area, first, second = polygon_moments(poly)
        return area, first, float(0.5 * (second.sum() - 2 * p @ first + area * (p @ p))) if cost \
            else math.nan
    pts, w = polygon_rule(poly, density.polygon_order)
    w = w * density(pts)
    if not cost:
        return float(w.sum()), w @ pts, math.nan
    d = pts - p
    return float(w.sum()), w @ pts, float(0.5 * (w @ (d * d).sum(axis=1)))


def cells_integrals(cells: Cells, P: np.ndarray, density: Density
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`cell_integrals` of every cell at once: mass (n,), first moment (n, 2) and cost (n,).

    The same formulas, on the padded vertices (uniform: the closed-form moments; otherwise the
    Gauss rule on every cell's fan triangles, all evaluated in one call of the density), so they
    agree with the cell-by-cell ones up to the order of the sums."""
    P = np.asarray(P, float).reshape(-1, 2)
    n = len(P)
    X, Y, cnt = cells.x, cells.y, cells.count
    polygon = cnt >= 3
    if density.uniform:
        nxt = cells.next_index()
        X1, Y1 = np.take_along_axis(X, nxt, 1), np.take_along_axis(Y, nxt, 1)
        cross = np.where(np.arange(X.shape[1]) < cnt[:, None], X * Y1 - X1 * Y, 0.0)
        cross[~polygon] = 0.0
        area = cross.sum(axis=1) / 2
        first = np.column_stack([((X + X1) * cross).sum(axis=1), ((Y + Y1) * cross).sum(axis=1)]) / 6
        second = (((X * X + X * X1 + X1 * X1) * cross).sum(axis=1)
                  + ((Y * Y + Y * Y1 + Y1 * Y1) * cross).sum(axis=1)) / 12
        cost = 0.5 * (second - 2 * (P * first).sum(axis=1) + area * (P * P).sum(axis=1))
        return area, first, cost
    fans = np.maximum(cnt - 2, 0)
    cell = np.repeat(np.arange(n), fans)  # fan triangles (v_0, v_t, v_t+1) of every cell
    t = np.arange(len(cell)) - np.repeat(np.cumsum(fans) - fans, fans) + 1
    # x and y apart, as contiguous (triangles, points) arrays: the same operations per element
    # as on (triangles, points, 2), without strided passes over the last axis
    ax, ay = X[cell, 0], Y[cell, 0]
    e1x, e1y = X[cell, t] - ax, Y[cell, t] - ay
    e2x, e2y = X[cell, t + 1] - ax, Y[cell, t + 1] - ay
    ref, rw = polygon_rule(REFERENCE_TRIANGLE, density.polygon_order)  # its points are the rule's
    twice_area = np.abs(e1x * e2y - e1y * e2x)
    r0, r1 = ref[:, 0], ref[:, 1]
    px = ax[:, None] + r0 * e1x[:, None] + r1 * e2x[:, None]
    py = ay[:, None] + r0 * e1y[:, None] + r1 * e2y[:, None]
    phi = density(np.column_stack([px.ravel(), py.ravel()])).reshape(len(cell), -1)
    w = twice_area[:, None] * rw[None, :] * phi
    dx, dy = px - P[cell, 0][:, None], py - P[cell, 1][:, None]
    mass = np.bincount(cell, w.sum(axis=1), minlength=n)
    first = np.column_stack([np.bincount(cell, (w * q).sum(axis=1), minlength=n) for q in (px, py)])
    cost = 0.5 * np.bincount(cell, (w * (dx * dx + dy * dy)).sum(axis=1), minlength=n)
    return mass, first, cost


_last_integrals: tuple[Cells, Density, tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None


def voronoi_integrals(P: np.ndarray, density: Density) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`cells_integrals` of :func:`tessellate` (P), read-only. The last configuration's
    are kept with its cells, so H_V sampled at an instant and the full-knowledge steps taken
    then share one pass (a Gauss rule over 1000 cells is ~20 ms)."""
    global _last_integrals
    P = np.asarray(P, float).reshape(-1, 2)
    cells = tessellate(P)  # the same object for the same P, hence the identity test
    if _last_integrals is not None and _last_integrals[0] is cells and _last_integrals[1] is density:
        return _last_integrals[2]
    out = cells_integrals(cells, P, density)
    for a in out:
        a.flags.writeable = False
    _last_integrals = cells, density, out
    return out


def voronoi_cost(P: np.ndarray, density: Density) -> float:
    """H_V = sum_i int_{V_i} |q - p_i|^2 / 2 phi dq on exact cells (:func:`tessellate`, which
    a caller drawing the same configuration's cells shares)."""
    return float(voronoi_integrals(P, density)[2].sum())


# ---- potential field herding (8)-(10) -----------------------------------------------------


def potential_cost(P: np.ndarray) -> float:
    """H_pot = sum_i sum_{j != i} (1/6) r_ij^-2 - r_ij^-1 (coincident pairs are left out)."""
    P = np.asarray(P, float)
    r = np.sqrt(((P[:, None] - P[None]) ** 2).sum(axis=2))
    r = r[~np.eye(len(P), dtype=bool) & (r > 0)]
    return float((r ** -2 / 6 - 1 / r).sum())


def potential_velocity(p: np.ndarray, others: np.ndarray) -> np.ndarray:
    """sum_j (r^-2 - r^-3 / 3) (p_j - p)/r, which is -1/2 dH_pot/dp (the 1/2 goes into the gain)."""
    return _potential(p, others)[0]


def _potential(p: np.ndarray, others: np.ndarray) -> tuple[np.ndarray, float]:
    """The velocity of :func:`potential_velocity` and a bound on its stiffness |dv/dp|.

    With the pair force phi(r) = r^-2 - r^-3 / 3 along e = (p_j - p) / r, dv/dp has the
    eigenvalues phi'(r) along e and phi(r) / r across it for each neighbour, so the sum over
    neighbours of the larger magnitude bounds its norm. It grows as r^-4 at close range.
    """
    d = np.asarray(others, float).reshape(-1, 2) - p
    r = np.sqrt((d * d).sum(axis=1))
    keep = r > 0
    d, r = d[keep], r[keep]
    force = r ** -2 - r ** -3 / 3
    stiffness = np.maximum(np.abs(-2 * r ** -3 + r ** -4), np.abs(force) / r).sum()
    return (force / r) @ d, float(stiffness)


# ---- one robot's control, and everyone's ----------------------------------------------------


def _finish(law: Law, p: np.ndarray, mass: float, first: np.ndarray) -> Control:
    centroid = first / mass if mass > 0 else p.copy()
    if law.step == "lloyd":
        u = law.gain * (centroid - p)
    else:
        u = law.gain * (first - mass * p)
    residual = float(np.linalg.norm(centroid - p))
    return Control(u, float(mass), centroid, residual, REACH["coverage"] * residual)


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
    v, stiffness = _potential(p, others)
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
        mass, first, _ = cell_integrals(voronoi_cell(own, neighbours, before), own, grid.density,
                                        cost=False)
        return _finish(law, own, mass, first)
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


def integrate(p: np.ndarray, u: np.ndarray, dt: float, max_speed: float,
              reach: float | np.ndarray = math.inf) -> np.ndarray:
    """One Euler step of p' = u, at most ``max_speed`` and never longer than ``reach`` (a
    :class:`Control`'s: the step then cannot overshoot), kept inside Q. Works on (2,) or (n, 2)
    with ``reach`` a scalar or (n,)."""
    if type(reach) is float and type(u) is np.ndarray and type(p) is np.ndarray \
            and u.dtype == np.float64 and u.shape == (2,) and p.shape == (2,):
        return _integrate_one(p, u, dt, max_speed, reach)  # a robot's tick, without numpy's checks
    u = np.asarray(u, float)
    if u.shape == (2,) and np.shape(p) == (2,) and np.ndim(reach) == 0:
        return _integrate_one(p, u, dt, max_speed, float(reach))
    step = np.sqrt((u * u).sum(axis=-1, keepdims=True)) * dt
    longest = np.minimum(max_speed * dt, np.asarray(reach, float)[..., None])
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(step > longest, longest / step, 1.0)
    return np.clip(p + u * scale * dt, 0.0, 1.0)


def _integrate_one(p: np.ndarray, u: np.ndarray, dt: float, max_speed: float, reach: float
                   ) -> np.ndarray:
    """:func:`integrate` of one robot in plain floats (a robot's tick calls it: numpy's
    per-call cost was ~10 us of it), with numpy's arithmetic: the same operations in the same
    order, NaN propagating through the min as in np.minimum."""
    (px, py), (ux, uy) = p.tolist(), u.tolist()
    step = math.sqrt(ux * ux + uy * uy) * dt
    cap = max_speed * dt
    longest = math.nan if cap != cap or reach != reach else min(cap, reach)  # as np.minimum
    scale = longest / step if step > longest else 1.0
    return np.array([_clip01(px + ux * scale * dt), _clip01(py + uy * scale * dt)])


def _clip01(x: float) -> float:
    """np.clip(x, 0.0, 1.0) of a float, as numpy gives it: NaN and -0.0 stay what they are."""
    x = 0.0 if x < 0.0 else x
    return 1.0 if x > 1.0 else x


def initial_positions(n: int, seed: int, initial) -> np.ndarray:
    """Start positions (n, 2): "random" in Q, "corner" in [0, 0.25]^2 (both seeded) or a list."""
    if not isinstance(initial, str):
        return np.array(initial, float).reshape(n, 2)
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(0,)))
    side = 1.0 if initial == "random" else 0.25
    return rng.uniform(0.0, side, size=(n, 2))
