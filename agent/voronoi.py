"""Exact Voronoi cells on polygons: the law alpha = -inf (Voronoi, Cortes et al.).

Each cell is Q clipped by bisector half-planes; for uniform phi its mass, centroid and second
moment are closed-form polygon moments, otherwise a Gauss rule on the polygon. A robot clips its
one cell in plain floats (``cell_vertices``); H_V, the drawing and the full-knowledge reference
take every cell at once in numpy (``tessellate``, ``cells_integrals``), the same cells to
rounding.

The geometry needs no grid and no mixing function (the limit of g_alpha at alpha = -inf is
min_j f_j, whose weights are the cells' indicators), so it stands apart from ``agent.mixing``;
``agent.control`` integrates a robot's cell into its control, and the supervisor draws the cells.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from swarm_emulator.agent.density import Density, polygon_rule

UNIT_SQUARE = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
REFERENCE_TRIANGLE = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])

# Robots whose squared distance is below this stand at one point: no bisector (its square
# underflows), so they split a cell by id (see the tie rule below). Any larger distance has a
# bisector good to the rounding of the coordinates, and a threshold at a distance a bisector
# still resolves would leave slivers that belong to no one: two robots 1e-13 apart, each near
# a third robot, split along one line but bound their cells by two different bisectors.
COINCIDENT = 1e-300
# A polygon of fewer vertices than this has its moments summed in Python floats: numpy sums
# fewer than 8 numbers one after another from 0 (in eight interleaved sums from 8 on), so the
# two agree to the bit
SMALL = 8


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
    if max(s) <= 0:  # (finite coordinates: no NaN to compare)
        return poly
    out = []
    for q, q1, sp, sq in zip(poly, poly[1:] + poly[:1], s, s[1:] + s[:1]):
        if sp <= 0:
            out.append(q)
        if (sp <= 0) != (sq <= 0):
            f = sp / (sp - sq)
            out.append((q[0] + f * (q1[0] - q[0]), q[1] + f * (q1[1] - q[1])))
    return out


def voronoi_cell(p: np.ndarray, others: np.ndarray, before: int = 0) -> np.ndarray:
    """The Voronoi cell of ``p`` among ``others``, clipped to Q, as polygon vertices (k, 2)
    (:func:`cell_vertices`' list as an array)."""
    return np.array(cell_vertices(p, others, before), float).reshape(-1, 2)


def cell_vertices(p: np.ndarray, others: np.ndarray, before: int = 0) -> list[tuple[float, float]]:
    """The vertices of the Voronoi cell of ``p`` among ``others``, clipped to Q, as a list of
    (x, y), which a robot's tick integrates as they are (:func:`cell_mass_first`): an array
    made of them and unmade again were numpy calls, and each costs several microseconds on a
    tick that finds its caches cold (docs/benchmarks.md).

    Neighbours are clipped nearest first, and the loop stops at the first one farther than
    twice the cell's farthest vertex from ``p`` (the radius of security of Cortes, Martinez and
    Bullo): its bisector, and every farther one, lies beyond the cell. So a cell costs its few
    Voronoi neighbours, not the whole swarm, and the result is exact.

    The first ``before`` rows of ``others`` are the robots with lower ids than ``p``'s; only a
    robot at the same position (within COINCIDENT) needs to know, to split the cell they share
    (see the rule above: with ``before`` = 0, ``p`` takes the part below the line)."""
    px, py = float(p[0]), float(p[1])
    # in plain floats, as numpy computes them: x - px, then ax * ax + ay * ay
    near = sorted((ax * ax + ay * ay, j, ax, ay) for j, (ax, ay) in
                  enumerate((x - px, y - py) for x, y in np.asarray(others, float).reshape(-1, 2).tolist()))
    poly = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)]
    reach2 = max((x - px) ** 2 + (y - py) ** 2 for x, y in poly)
    for dj, j, ax, ay in near:  # nearest first; ties by index, as a stable argsort
        if dj < COINCIDENT:  # a twin: the half-plane y >= py if it has the lower id, else y <= py
            clipped = clip_halfplane(poly, 0.0, -1.0, -py) if j < before else \
                clip_halfplane(poly, 0.0, 1.0, py)
        elif dj > 4.0 * reach2:
            break
        else:
            clipped = clip_halfplane(poly, ax, ay, ax * px + ay * py + 0.5 * dj)
        if clipped is not poly:
            poly = clipped
            if not poly:
                break
            reach2 = max((x - px) ** 2 + (y - py) ** 2 for x, y in poly)
    return poly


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
    for a few thousand robots. Measured in ``benchmarks/geometry.py``."""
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


def polygon_moments(poly: np.ndarray | list) -> tuple[float, np.ndarray, np.ndarray]:
    """Area, first moment (int q dq) and (int x^2, int y^2) of a polygon ((k, 2) vertices, or
    a list of (x, y) as :func:`cell_vertices` gives them), in closed form."""
    if len(poly) < 3:
        return 0.0, np.zeros(2), np.zeros(2)
    if len(poly) < SMALL:  # a cell's handful of vertices: in floats (_small_moments)
        return _small_moments(poly if type(poly) is list else poly.tolist())
    poly = np.asarray(poly, float)
    x, y = poly[:, 0], poly[:, 1]
    x1, y1 = np.roll(x, -1), np.roll(y, -1)
    cross = x * y1 - x1 * y
    area = cross.sum() / 2
    first = np.array([((x + x1) * cross).sum(), ((y + y1) * cross).sum()]) / 6
    second = np.array([((x * x + x * x1 + x1 * x1) * cross).sum(),
                       ((y * y + y * y1 + y1 * y1) * cross).sum()]) / 12
    return float(area), first, second


def _small_moments(poly: list[list[float]] | list[tuple[float, float]]
                   ) -> tuple[float, np.ndarray, np.ndarray]:
    """:func:`polygon_moments` of fewer than ``SMALL`` vertices in plain floats: numpy adds
    fewer than 8 numbers one after another from 0, so these are its results to the bit
    (tested), without numpy's per-call cost, which was much of a robot's Voronoi tick ("law" of
    benchmarks/tick_parts.py: docs/benchmarks.md)."""
    a, fx, fy, sx, sy = _small_sums(poly)
    return a, np.array([fx, fy]), np.array([sx, sy])


def _small_sums(poly: list[list[float]] | list[tuple[float, float]]
                ) -> tuple[float, float, float, float, float]:
    """A small polygon's area, first moment (x, y) and second moments (x^2, y^2), in floats."""
    a = fx = fy = sx = sy = 0.0
    for (x, y), (x1, y1) in zip(poly, poly[1:] + poly[:1]):
        c = x * y1 - x1 * y
        a += c
        fx += (x + x1) * c
        fy += (y + y1) * c
        sx += (x * x + x * x1 + x1 * x1) * c
        sy += (y * y + y * y1 + y1 * y1) * c
    return a / 2, fx / 6, fy / 6, sx / 12, sy / 12


def cell_mass_first(poly: np.ndarray | list, density: Density) -> tuple[float, float, float]:
    """A cell's mass and first moment (x, y) in floats, as :func:`cell_integrals` gives them:
    a robot's step, where the usual cell (uniform phi, 3 to ``SMALL`` - 1 vertices) is summed
    in floats to the end, with no array made."""
    if density.uniform and 3 <= len(poly) < SMALL:
        return _small_sums(poly if type(poly) is list else poly.tolist())[:3]
    mass, (fx, fy), _ = cell_integrals(poly, None, density, cost=False)
    return mass, fx, fy


def cell_integrals(poly: np.ndarray, p: np.ndarray, density: Density, cost: bool = True
                   ) -> tuple[float, np.ndarray, float]:
    """Mass int phi, first moment int q phi and cost int |q - p|^2 / 2 phi over a cell ((k, 2)
    vertices or a list of (x, y)); the cost is NaN, and not integrated, with ``cost = False``
    (a robot's step does not use it)."""
    if len(poly) < 3:
        return 0.0, np.zeros(2), 0.0 if cost else math.nan
    if density.uniform:
        area, first, second = polygon_moments(poly)
        return area, first, float(0.5 * (second.sum() - 2 * p @ first + area * (p @ p))) if cost \
            else math.nan
    pts, w = polygon_rule(np.asarray(poly, float), density.polygon_order)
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
