"""Voronoi cells on exact polygons: all at once (``voronoi_cells``) against one at a time
(``voronoi_cell``), and the invariants of a tessellation, on layouts built to be awkward:
collinear, cocircular, on the boundary of Q, coincident and nearly coincident robots."""

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from swarm_emulator.agent import control as C
from swarm_emulator.agent import voronoi as V
from swarm_emulator.agent.density import Gaussians, Grid, Uniform, polygon_rule

PAPER = Gaussians([(0.2, 0.2), (0.8, 0.8)], [0.2, 0.2], [1.0, 1.0])
positions = st.lists(
    st.tuples(st.floats(0.02, 0.98), st.floats(0.02, 0.98)), min_size=2, max_size=7
).map(np.array)
coordinate = st.one_of(st.floats(0.0, 1.0), st.sampled_from([0.0, 1.0, 0.5]))


@st.composite
def spread(draw, n):
    return np.array(draw(st.lists(st.tuples(coordinate, coordinate), min_size=n, max_size=n)))


@st.composite
def collinear(draw, n):
    (x0, y0), angle = draw(st.tuples(coordinate, coordinate)), draw(st.floats(0, math.pi))
    t = np.array(draw(st.lists(st.floats(-1.5, 1.5), min_size=n, max_size=n)))
    return np.clip(np.column_stack([x0 + t * math.cos(angle), y0 + t * math.sin(angle)]), 0, 1)


@st.composite
def cocircular(draw, n):
    cx, cy = draw(st.floats(0.2, 0.8)), draw(st.floats(0.2, 0.8))
    r = draw(st.floats(0.01, 0.2))
    even = draw(st.booleans())  # evenly spaced: exact ties in distance everywhere
    a = np.linspace(0, 2 * math.pi, n, endpoint=False) if even else \
        np.array(draw(st.lists(st.floats(0, 2 * math.pi), min_size=n, max_size=n)))
    return np.column_stack([cx + r * np.cos(a), cy + r * np.sin(a)])


@st.composite
def twins(draw, n):
    """Some robots on top of others, exactly or within a gap on either side of COINCIDENT (the
    square of 1e-160 underflows) or a gap a bisector only just resolves."""
    P = draw(spread(max(1, n // 2)))
    copies = np.array(draw(st.lists(st.integers(0, len(P) - 1), min_size=n - len(P), max_size=n - len(P))),
                      dtype=int)
    gap = draw(st.sampled_from([0.0, 1e-160, 1e-140, 1e-17, 1e-13, 1e-9]))
    angle = draw(st.floats(0, 2 * math.pi))
    extra = np.clip(P[copies] + gap * np.array([math.cos(angle), math.sin(angle)]), 0, 1)
    return np.vstack([P, extra])


layouts = st.integers(1, 40).flatmap(
    lambda n: st.one_of(spread(n), collinear(n), cocircular(n), twins(n)))


def _one_at_a_time(P):
    return [V.voronoi_cell(P[i], np.delete(P, i, axis=0), before=i) for i in range(len(P))]


@settings(max_examples=60, deadline=None)
@given(P=layouts)
def test_cells_tile_the_square_are_convex_and_hold_their_robot(P):
    cells = V.voronoi_cells(P)
    assert len(cells) == len(P)
    assert sum(V.polygon_moments(c)[0] for c in cells) == pytest.approx(1.0, abs=1e-9)
    for i, c in enumerate(cells):
        if len(c) == 0:  # a twin between a lower and a higher id (a flat cell), or a strip
            # next to a robot a hair away, too thin for doubles
            assert np.delete(((P - P[i]) ** 2).sum(axis=1), i).min() < 1e-24
            continue
        edges = np.roll(c, -1, axis=0) - c
        # convex, counter-clockwise: every turn is to the left (or none, at a repeated vertex)
        turn = edges[:, 0] * np.roll(edges, -1, axis=0)[:, 1] - edges[:, 1] * np.roll(edges, -1, axis=0)[:, 0]
        assert (turn >= -1e-12).all()
        # the robot is on the inner side of every edge (on it, for twins and robots on Q's side)
        rel = P[i] - c
        assert (edges[:, 0] * rel[:, 1] - edges[:, 1] * rel[:, 0] >= -1e-12).all()
        # and no vertex is closer to another robot than to its own
        d = np.linalg.norm(c[:, None] - P[None], axis=2)
        assert (d[:, i] <= d.min(axis=1) + 1e-9).all()


@settings(max_examples=60, deadline=None)
@given(P=layouts)
def test_cells_at_once_are_the_cells_one_at_a_time(P):
    for c, alone in zip(V.voronoi_cells(P), _one_at_a_time(P)):
        a, b = V.polygon_moments(c), V.polygon_moments(alone)
        assert a[0] == pytest.approx(b[0], abs=1e-12)
        assert np.allclose(a[1], b[1], atol=1e-12) and np.allclose(a[2], b[2], atol=1e-12)


@pytest.mark.parametrize("density", [Uniform(), PAPER], ids=["uniform", "gaussians"])
@settings(max_examples=12, deadline=None)
@given(P=layouts)
def test_integrals_at_once_are_the_integrals_one_at_a_time(density, P):
    mass, first, cost = V.cells_integrals(V.tessellate(P), P, density)
    for i, cell in enumerate(V.voronoi_cells(P)):
        m, f, h = V.cell_integrals(cell, P[i], density)
        assert mass[i] == pytest.approx(m, abs=1e-13) and cost[i] == pytest.approx(h, abs=1e-13)
        assert np.allclose(first[i], f, atol=1e-13)


@pytest.mark.parametrize("density", [Uniform(), PAPER], ids=["uniform", "gaussians"])
@settings(max_examples=30, deadline=None)
@given(P=layouts)
def test_a_robots_cell_in_floats_integrates_to_the_bit_as_its_array(density, P):
    # a robot's step: the vertices as a list, the moments in floats (cell_mass_first)
    for i in range(len(P)):
        others = np.delete(P, i, axis=0)
        mass, first, _ = V.cell_integrals(V.voronoi_cell(P[i], others, i), P[i], density, cost=False)
        assert V.cell_mass_first(V.cell_vertices(P[i], others, i), density) == (mass, *first.tolist())


@settings(max_examples=12, deadline=None)
@given(P=layouts)
def test_each_robots_step_is_its_full_knowledge_control(P):
    grid = Grid(4, PAPER)  # unused by the Voronoi law, which integrates on the polygons
    law = C.Law("voronoi", -math.inf, 2.0)
    reference = C.full_knowledge_controls(P, law, grid)
    for i in range(len(P)):
        own = C.robot_control(P[i], np.delete(P, i, axis=0), law, grid, before=i)
        assert np.allclose(own.u, reference[i].u, atol=1e-11)
        assert own.mass == pytest.approx(reference[i].mass, abs=1e-12)


def test_many_robots_in_a_corner_still_tile():
    """Cells at the edge of a cluster reach across Q: their radius of security holds every
    robot, past the nearest ones tessellate looks at first."""
    P = np.random.default_rng(7).uniform(0, 0.1, (120, 2))
    cells = V.voronoi_cells(P)
    assert sum(V.polygon_moments(c)[0] for c in cells) == pytest.approx(1.0, abs=1e-12)
    for c, alone in zip(cells, _one_at_a_time(P)):
        assert V.polygon_moments(c)[0] == pytest.approx(V.polygon_moments(alone)[0], abs=1e-12)


def test_robots_a_hair_apart_next_to_a_third_leave_no_sliver_unowned():
    """Robots 1e-13 apart used to count as one point (squared distance under 1e-24): the first
    took the cell as if the other were not there, the second got none, yet the third robot's
    cell was still bounded by both bisectors, so 5e-8 of Q belonged to no cell. They now have a
    bisector like any two robots."""
    P = np.array([[0.0, 1e-6], [1e-13, 1e-6], [0.0, 0.0]])
    cells = V.voronoi_cells(P)
    assert sum(V.polygon_moments(c)[0] for c in cells) == pytest.approx(1.0, abs=1e-15)
    # robot 2 keeps what is below its bisector with robot 1, y = 5e-7 - 1e-7 x: area 4.5e-7
    assert V.polygon_moments(cells[2])[0] == pytest.approx(4.5e-7, rel=1e-9)


# robots a hair apart (the square of the gap underflows), where some cells are empty
@example(P=np.array([[0.0, 0.0]] * 18 + [[1.0, 0.0]] + [[5.403023058681398e-161, 8.414709848078966e-161]] * 20),
         reach=0.0, seed=0, ghosts=[])
@settings(max_examples=80, deadline=None)
@given(P=layouts, reach=st.floats(0.0, 1.5), seed=st.integers(0, 2**40),
       ghosts=st.lists(st.tuples(coordinate, coordinate), max_size=3))
def test_a_cell_the_simulator_takes_from_the_tessellation_is_the_cell_of_the_robots_view(
        P, reach, seed, ghosts):
    # The simulator gives a robot whose view is not the swarm its cell of the whole swarm's
    # tessellation when it finds that cell to be its view's (sim._Simulation._cell_in_view,
    # told the points in which the two differ). A view here: the robots within ``reach``, less
    # a few, some of them where they were a moment ago, and robots gone (``ghosts``).
    from swarm_emulator.experiments.run.sim import _Simulation

    n, rng = len(P), np.random.default_rng(seed)
    d = np.sqrt(((P[:, None] - P[None]) ** 2).sum(axis=2))
    known = (d <= reach) & (rng.random((n, n)) < 0.8)
    np.fill_diagonal(known, False)
    stale = known & (rng.random((n, n)) < 0.2)
    old = np.clip(P[None] + stale[..., None] * rng.normal(0, 0.05, (n, n, 2)), 0, 1)  # heard at
    G = np.array(ghosts, float).reshape(-1, 2)
    missing = ~known
    np.fill_diagonal(missing, False)
    k_true, j_true = np.nonzero(missing | stale)
    k_old, j_old = np.nonzero(stale)
    k = np.concatenate([k_true, k_old, np.repeat(np.arange(n), len(G))])
    points = np.concatenate([P[j_true], old[k_old, j_old], np.tile(G, (n, 1))])
    taken = _Simulation._cell_in_view(P, k, points)
    cells = V.voronoi_cells(P)
    for i in np.flatnonzero(taken):
        view = np.flatnonzero(known[i])  # in id order, the robots gone after
        own = V.voronoi_cell(P[i], np.vstack([old[i, view], G]), before=int((view < i).sum()))
        a, b = V.polygon_moments(cells[i]), V.polygon_moments(own)
        assert a[0] == pytest.approx(b[0], abs=1e-12)
        assert np.allclose(a[1], b[1], atol=1e-12) and np.allclose(a[2], b[2], atol=1e-12)


@pytest.fixture(scope="module")
def gauss60():
    return Grid(60, PAPER)


@settings(max_examples=40, deadline=None)
@given(P=positions)
def test_voronoi_cells_tile_the_square_and_contain_their_centroid(P):
    cells = V.voronoi_cells(P)
    areas = [V.polygon_moments(c)[0] for c in cells]
    assert sum(areas) == pytest.approx(1.0, abs=1e-9)
    for i, c in enumerate(cells):
        area, first, _ = V.polygon_moments(c)
        if area < 1e-9:
            continue
        centroid = first / area
        # inside the convex cell: on the inner side of every edge
        edges = np.roll(c, -1, axis=0) - c
        rel = centroid - c
        assert (edges[:, 0] * rel[:, 1] - edges[:, 1] * rel[:, 0] >= -1e-9).all()
        # and every point of the cell is closest to its own robot
        d = np.linalg.norm(c[:, None] - P[None], axis=2)
        assert np.allclose(d[:, i], d.min(axis=1), atol=1e-9)


def test_coincident_and_nearly_coincident_robots_still_tile():
    for gap in (0.0, 3.5e-18):
        P = np.array([[0.02, 0.02], [0.02, 0.02 + gap], [0.7, 0.4]])
        assert sum(V.polygon_moments(c)[0] for c in V.voronoi_cells(P)) == pytest.approx(1.0)


def test_polygon_moments_of_unit_square_and_triangle():
    area, first, second = V.polygon_moments(V.UNIT_SQUARE)
    assert (area, *first, *second) == pytest.approx((1.0, 0.5, 0.5, 1 / 3, 1 / 3))
    tri = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    assert V.polygon_moments(tri)[0] == pytest.approx(0.5)
    assert V.polygon_moments(tri)[1] == pytest.approx([1 / 6, 1 / 6])


def test_cells_integrals_gauss_rule_is_the_interleaved_formula_to_the_bit():
    # cells_integrals evaluates the Gauss rule on x and y apart; it must give exactly what the
    # same rule on (triangles, points, 2) arrays gives (its form before), cells of 1-300 robots.
    for n, seed in ((1, 0), (7, 1), (60, 2), (300, 3)):
        P = np.random.default_rng(seed).uniform(0, 0.3 if seed == 2 else 1.0, size=(n, 2))
        cells = V.tessellate(P)
        X, Y, cnt = cells.x, cells.y, cells.count
        fans = np.maximum(cnt - 2, 0)
        cell = np.repeat(np.arange(n), fans)
        t = np.arange(len(cell)) - np.repeat(np.cumsum(fans) - fans, fans) + 1
        a = np.column_stack([X[cell, 0], Y[cell, 0]])
        e1 = np.column_stack([X[cell, t], Y[cell, t]]) - a
        e2 = np.column_stack([X[cell, t + 1], Y[cell, t + 1]]) - a
        ref, rw = polygon_rule(V.REFERENCE_TRIANGLE, PAPER.polygon_order)
        twice_area = np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
        pts = a[:, None, :] + ref[None, :, :1] * e1[:, None, :] + ref[None, :, 1:] * e2[:, None, :]
        w = twice_area[:, None] * rw[None, :] * PAPER(pts.reshape(-1, 2)).reshape(len(cell), -1)
        d = pts - P[cell][:, None, :]
        mass = np.bincount(cell, w.sum(axis=1), minlength=n)
        first = np.column_stack([np.bincount(cell, (w * pts[..., k]).sum(axis=1), minlength=n)
                                 for k in range(2)])
        cost = 0.5 * np.bincount(cell, (w * (d * d).sum(axis=2)).sum(axis=1), minlength=n)
        for got, want in zip(V.cells_integrals(cells, P, PAPER), (mass, first, cost)):
            assert got.tobytes() == want.tobytes()


def test_coincident_robots_split_their_cell_by_id_the_same_in_both_functions(gauss60):
    """Issue 9: coincident robots split the cell they share along the horizontal line through
    their point, the lowest id below and the highest above (any in between get the line),
    and the per-robot cell, told which neighbours have lower ids, is the same cell.

    Robots 0, 2 and 3 stand at (0.3, 0.4), robot 1 at (0.7, 0.6): the shared cell is
    2x + y <= 1.5 in Q, of area 1/2, of which 0.26 lies below y = 0.4 and 0.24 above."""
    P = np.array([[0.3, 0.4], [0.7, 0.6], [0.3, 0.4], [0.3, 0.4]])
    cells = V.voronoi_cells(P)
    areas = [V.polygon_moments(c)[0] for c in cells]
    assert areas == pytest.approx([0.26, 0.5, 0.0, 0.24], abs=1e-12)
    law = C.Law("voronoi", -math.inf)
    reference = C.full_knowledge_controls(P, law, gauss60)
    for i in range(len(P)):
        others = np.delete(P, i, axis=0)  # in id order: the first i have lower ids
        alone = V.voronoi_cell(P[i], others, before=i)
        assert V.polygon_moments(alone)[0] == pytest.approx(areas[i], abs=1e-12)
        assert np.allclose(V.polygon_moments(alone)[1], V.polygon_moments(cells[i])[1], atol=1e-12)
        u = C.robot_control(P[i], others, law, gauss60, before=i).u
        assert np.allclose(u, reference[i].u, atol=1e-12)
    # the two outer twins are driven apart, not kept together
    assert reference[0].u[1] < 0 < reference[3].u[1]


@settings(max_examples=300, deadline=None)
@given(st.integers(3, 9), st.integers(0, 2**32 - 1), st.sampled_from([1e-3, 1.0, 1e3]))
def test_a_cells_moments_in_floats_are_numpys_to_the_bit(n, seed, scale):
    # fewer than 8 vertices are summed in plain floats (_small_moments), as numpy does
    poly = np.random.default_rng(seed).random((n, 2)) * scale
    x, y = poly[:, 0], poly[:, 1]
    x1, y1 = np.roll(x, -1), np.roll(y, -1)
    cross = x * y1 - x1 * y
    area, first, second = V.polygon_moments(poly)
    assert area == float(cross.sum() / 2)
    assert first.tolist() == (np.array([((x + x1) * cross).sum(), ((y + y1) * cross).sum()]) / 6).tolist()
    assert second.tolist() == (np.array([((x * x + x * x1 + x1 * x1) * cross).sum(),
                                         ((y * y + y * y1 + y1 * y1) * cross).sum()]) / 12).tolist()


def _clip_by_index(poly, ax, ay, b):
    """clip_halfplane as it was written, vertex by index (the reference of its loop)."""
    s = [ax * x + ay * y - b for x, y in poly]
    if all(v <= 0 for v in s):
        return poly
    out, n = [], len(poly)
    for k in range(n):
        sp, sq = s[k], s[(k + 1) % n]
        if sp <= 0:
            out.append(poly[k])
        if (sp <= 0) != (sq <= 0):
            (x0, y0), (x1, y1) = poly[k], poly[(k + 1) % n]
            f = sp / (sp - sq)
            out.append((x0 + f * (x1 - x0), y0 + f * (y1 - y0)))
    return out


def _cell_by_numpy(p, others, before):
    """voronoi_cell as it was written in numpy: distances by array arithmetic, nearest first by
    a stable argsort, clipped vertex by index (the reference its plain floats must give, to
    the bit)."""
    px, py = float(p[0]), float(p[1])
    a = others - (px, py)
    d2 = (a * a).sum(axis=1)
    poly = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)]
    reach2 = max((x - px) ** 2 + (y - py) ** 2 for x, y in poly)
    for j in np.argsort(d2, kind="stable").tolist():
        dj = float(d2[j])
        if dj < V.COINCIDENT:
            clipped = _clip_by_index(poly, 0.0, -1.0, -py) if j < before else _clip_by_index(poly, 0.0, 1.0, py)
        elif dj > 4.0 * reach2:
            break
        else:
            ax, ay = float(a[j, 0]), float(a[j, 1])
            clipped = _clip_by_index(poly, ax, ay, ax * px + ay * py + 0.5 * dj)
        if clipped is not poly:
            poly = clipped
            if not poly:
                break
            reach2 = max((x - px) ** 2 + (y - py) ** 2 for x, y in poly)
    return np.array(poly, float).reshape(-1, 2)


@settings(max_examples=200, deadline=None)
@given(P=layouts, data=st.data())
def test_a_robots_cell_in_plain_floats_is_numpys_to_the_bit(P, data):
    # ties in distance (layouts on a lattice) and twins included: the order and every vertex
    i = data.draw(st.integers(0, len(P) - 1))
    others = np.delete(P, i, axis=0)
    before = data.draw(st.integers(0, len(others)))
    assert V.voronoi_cell(P[i], others, before).tobytes() == _cell_by_numpy(P[i], others, before).tobytes()
