"""The deployment mathematics against analytic values, finite differences and invariants."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarm_emulator.agent import control as C
from swarm_emulator.agent.density import Gaussians, Grid, Uniform, load_grid, polygon_rule
from helpers import GRID3

UNIFORM = Uniform()
PAPER = Gaussians([(0.2, 0.2), (0.8, 0.8)], [0.2, 0.2], [1.0, 1.0])


@pytest.fixture(scope="module")
def grid60():
    return Grid(60, UNIFORM)


@pytest.fixture(scope="module")
def gauss60():
    return Grid(60, PAPER)


positions = st.lists(
    st.tuples(st.floats(0.02, 0.98), st.floats(0.02, 0.98)), min_size=2, max_size=7
).map(np.array)


def _separated(P, gap=0.02):
    d = np.linalg.norm(P[:, None] - P[None], axis=2) + np.eye(len(P))
    return d.min() >= gap


# the gradient is undefined where two robots coincide
distinct_positions = positions.filter(_separated)


# ---- the mixing function ----------------------------------------------------------------


@given(st.lists(st.floats(1e-6, 10.0), min_size=1, max_size=6),
       st.floats(-30.0, 0.99).filter(lambda a: abs(a) > 0.05))  # naive formula overflows nearer 0
def test_mixing_matches_definition(fs, alpha):
    f = np.array(fs)
    expected = (f ** alpha).sum() ** (1 / alpha)
    assert C.mixing(f, alpha)[0] == pytest.approx(expected, rel=1e-9)


@given(st.lists(st.floats(1e-6, 10.0), min_size=1, max_size=6), st.floats(-50.0, -1e-2))
def test_mixing_below_every_argument_for_negative_alpha(fs, alpha):
    # The paper says "for alpha < 1"; that holds for alpha < 0 only: for 0 < alpha < 1 the
    # sum of f^alpha exceeds each term and g >= max f (see the next test).
    f = np.array(fs)
    assert C.mixing(f, alpha)[0] <= f.min() * (1 + 1e-12)


def test_mixing_above_max_for_alpha_between_zero_and_one():
    assert C.mixing(np.array([1.0, 1.0]), 0.5)[0] == pytest.approx(4.0)


@given(st.lists(st.floats(1e-3, 1.0), min_size=2, max_size=6))
def test_mixing_tends_to_min(fs):
    f = np.array(fs)
    gaps = [C.mixing(f, a)[0] - f.min() for a in (-10.0, -100.0, -1000.0, -1e5)]
    assert all(g <= 1e-12 for g in gaps)
    # (sum f^a)^(1/a) >= n^(1/a) min f, so the gap is at most (1 - n^(1/a)) min f
    assert abs(gaps[-1]) <= (1 - len(f) ** (-1e-5)) * f.min() + 1e-15
    assert C.mixing(f, -math.inf)[0] == f.min()


def test_mixing_exact_at_zero_and_huge_alpha():
    f = np.array([[0.0, 0.3], [0.2, 0.0], [0.5, 0.7]])
    for alpha in (-1.0, -2.5, -300.0, -math.inf):
        assert C.mixing(f, alpha)[0] == 0.0 and C.mixing(f, alpha)[1] == 0.0
    # f^-300 overflows a double; the log domain does not
    assert C.mixing(np.array([1e-3, 2e-3]), -300.0)[0] == pytest.approx(1e-3, rel=1e-12)


def test_weights_limits():
    f = np.array([[0.0, 0.1, 0.4], [0.3, 0.1, 0.1], [0.2, 0.3, 0.12]])
    for alpha in (-1.0, -4.0, -200.0):
        w = C.mixing_weights(f, alpha, slice(None))
        assert w[:, 0].tolist() == [1.0, 0.0, 0.0]  # f_0 = 0: weight 1 for robot 0, 0 for others
    w = C.mixing_weights(f, -1e4, slice(None))
    assert w[0, 2] < 1e-12 and w[1, 2] == pytest.approx(1.0, abs=1e-3)  # Voronoi indicator
    assert (C.mixing_weights(f, 1.0, slice(None)) == 1.0).all()  # alpha = 1: weight 1, f = 0 too
    w = C.mixing_weights(f, 3.0, slice(None))
    assert np.isfinite(w).all() and w[0, 0] == 0.0  # alpha > 1: weight 0 where f_i = 0


def _weights_by_definition(f: np.ndarray, alpha: float, prior_w: float | None) -> np.ndarray:
    """(f_i / g)^(alpha - 1) with g = (sum_j f_j^alpha + w^alpha)^(1/alpha), column by column,
    straight from the definition (alpha < 0).

    Where some f_j = 0, g = 0 and f_i / g is 0/0: the weight there is the limit of the
    definition as q approaches the point. For the k robots at the point (k coincident robots,
    so their f are equal near it) f_i / g -> k^(-1/alpha), i.e. each holds an equal share 1/k
    of sum f^alpha and its weight is k^((1 - alpha)/alpha) (1 when it is alone there); for
    every other robot f_i / g -> inf and, alpha - 1 < 0, its weight -> 0."""
    n, m = f.shape
    out = np.zeros((n, m))
    for c in range(m):
        col = f[:, c]
        zero = col == 0
        if zero.any():
            k = zero.sum()
            out[zero, c] = float(k) ** ((1 - alpha) / alpha)
            continue
        total = (col ** alpha).sum() + (0.0 if prior_w is None else prior_w ** alpha)
        g = total ** (1 / alpha)
        out[:, c] = (col / g) ** (alpha - 1)
    return out


@given(st.lists(st.floats(1e-8, 1.0), min_size=2, max_size=6), st.booleans())
def test_minus_one_fast_path_equals_the_definition(fs, with_prior):
    f = np.array(fs)[:, None].repeat(3, axis=1)
    f[0, 1] = 0.0  # one robot at a quadrature point
    f[:2, 2] = 0.0  # two coincident robots at a quadrature point
    prior = 0.3 if with_prior else None
    fast = C.mixing_weights(f, -1.0, slice(None), prior)
    expected = _weights_by_definition(f, -1.0, prior)
    assert fast[:, 1].tolist() == [1.0] + [0.0] * (len(f) - 1)
    assert fast[:, 2].tolist() == [0.25, 0.25] + [0.0] * (len(f) - 2)
    # f >= 1e-8: the definition's powers stay far from overflow, so both agree to rounding
    assert np.allclose(fast, expected, rtol=1e-12, atol=1e-300)
    # the limit used for the f = 0 columns is the definition's: just off the point (its zeros
    # replaced by 1e-100, the robots there still coincident) the weights are the same to rounding
    near = f.copy()
    near[:, 1:] = np.where(f[:, 1:] == 0, 1e-100, f[:, 1:])
    assert np.allclose(_weights_by_definition(near, -1.0, prior)[:, 1:], expected[:, 1:],
                       rtol=1e-12, atol=1e-80)


def test_prior_bounds_the_cost():
    f = np.array([[5.0], [7.0]])
    for alpha in (-1.0, -3.0):
        assert C.mixing(f, alpha, prior_w=0.5)[0] <= 0.5
        w = C.mixing(f, alpha, prior_w=0.5)[0]
        assert w == pytest.approx((5 ** alpha + 7 ** alpha + 0.5 ** alpha) ** (1 / alpha))


# ---- H_alpha and its gradient ------------------------------------------------------------


def _finite_difference(P, law, grid, eps=1e-6):
    fd = np.zeros_like(P)
    for i in range(len(P)):
        for d in range(2):
            Pp, Pm = P.copy(), P.copy()
            Pp[i, d] += eps
            Pm[i, d] -= eps
            fd[i, d] = (C.cost(Pp, law, grid) - C.cost(Pm, law, grid)) / (2 * eps)
    return fd


@pytest.mark.parametrize("alpha", [-8.0, -2.0, -1.0, -0.5, 0.5, 1.0, 2.0])
@settings(max_examples=8, deadline=None)
@given(P=distinct_positions)
def test_gradient_matches_finite_differences(alpha, P, gauss60):
    law = C.Law("mixing", alpha)
    G = C.gradient(P, law, gauss60)
    fd = _finite_difference(P, law, gauss60)
    assert np.allclose(G, fd, rtol=1e-5, atol=1e-8 * max(1.0, np.abs(fd).max()))


@pytest.mark.parametrize("alpha", [-2.0, 0.5, 2.0])
@settings(max_examples=5, deadline=None)
@given(P=distinct_positions)
def test_gradient_with_a_prior_matches_finite_differences(alpha, P, gauss60):
    law = C.Law("mixing", alpha, prior_w=0.02)
    fd = _finite_difference(P, law, gauss60)
    assert np.allclose(C.gradient(P, law, gauss60), fd, rtol=1e-5, atol=1e-8 * max(1.0, np.abs(fd).max()))


@settings(max_examples=10, deadline=None)
@given(P=distinct_positions, uniform=st.booleans())
def test_voronoi_gradient_matches_finite_differences(P, uniform, grid60, gauss60):
    grid = grid60 if uniform else gauss60
    law = C.Law("voronoi", -math.inf)
    assert np.allclose(C.gradient(P, law, grid), _finite_difference(P, law, grid), atol=1e-7)


@settings(max_examples=10, deadline=None)
@given(P=distinct_positions)
def test_potential_gradient_matches_finite_differences(P, grid60):
    law = C.Law("potential")
    fd = _finite_difference(P, law, grid60, eps=1e-7)
    assert np.allclose(C.gradient(P, law, grid60), fd, rtol=1e-5, atol=1e-5)


def test_voronoi_grid_cost_is_one_over_108():
    assert C.voronoi_cost(GRID3, UNIFORM) == pytest.approx(1 / 108, rel=1e-12)
    # On a grid whose cells align with the cell edges the midpoint rule misses exactly
    # int (x - c)^2 over each cell of side h, i.e. H_grid = 1/108 - h^2 / 12.
    h = 1 / 120
    assert C.mixing_cost(GRID3, Grid(120, UNIFORM), -math.inf) == pytest.approx(1 / 108 - h * h / 12, rel=1e-12)
    assert C.mixing_cost(GRID3, Grid(120, UNIFORM), -200.0) == pytest.approx(1 / 108, rel=2e-2)


def test_robot_control_is_the_negative_gradient(gauss60):
    """Each robot's control, and everyone's at once, against -k dH/dp_i by central finite
    differences of ``cost`` (not ``gradient``, which shares its cell moments with
    ``all_controls``)."""
    rng = np.random.default_rng(3)
    P = rng.uniform(0, 1, (8, 2))
    for law in (C.Law("mixing", -1.0, 2.0), C.Law("mixing", -8.0, 2.0), C.Law("voronoi", -math.inf, 2.0),
                C.Law("potential", gain=0.1), C.Law("mixing", 2.0, 2.0, prior_w=0.05)):
        # eq. (10) is -1/2 dH_pot/dp: the factor 2 of the double sum goes into the gain
        scale = 0.5 if law.kind == "potential" else 1.0
        eps = 1e-7 if law.kind == "potential" else 1e-6
        fd = _finite_difference(P, law, gauss60, eps=eps)
        expected = -scale * law.gain * fd
        # central differences err by O(eps^2 d3H) (truncation) plus O(ulp(H) / eps)
        # (rounding): about 1e-8 of the largest component here (measured: at most 1.2e-8
        # relative), so 1e-6 relative leaves two orders of margin and still catches any
        # wrong factor or term
        fd_tol = 1e-8 * max(1.0, np.abs(expected).max())
        U = C.all_controls(P, law, gauss60)
        assert np.allclose(U, expected, rtol=1e-6, atol=fd_tol)
        for i in range(len(P)):
            u = C.robot_control(P[i], np.delete(P, i, axis=0), law, gauss60).u
            # culled tiles (alpha = -8) may differ by the bound of live_tiles
            tol = law.gain * C.WEIGHT_EPS * math.sqrt(2) + fd_tol
            assert np.allclose(u, expected[i], rtol=1e-6, atol=tol)


def test_lloyd_step_is_the_gradient_divided_by_the_mass(gauss60):
    P = np.random.default_rng(5).uniform(0, 1, (6, 2))
    raw = C.robot_control(P[0], P[1:], C.Law("mixing", -1.0, 3.0), gauss60)
    lloyd = C.robot_control(P[0], P[1:], C.Law("mixing", -1.0, 3.0, step="lloyd"), gauss60)
    assert np.allclose(lloyd.u * raw.mass, raw.u) and np.allclose(lloyd.u, 3.0 * (raw.centroid - P[0]))


def test_culled_tiles_change_the_control_by_less_than_the_bound():
    grid = Grid(100, PAPER)
    rng = np.random.default_rng(4)
    P = rng.uniform(0, 1, (12, 2))
    for alpha in (-8.0, -30.0):
        kept = C.live_tiles(P, grid, alpha, None)
        assert len(kept) < len(grid.lo)  # something was skipped ...
        law = C.Law("mixing", alpha)
        u = C.robot_control(P[0], P[1:], law, grid).u
        full = -C.gradient(P, law, grid)[0]
        assert np.abs(u - full).max() <= C.WEIGHT_EPS * math.sqrt(2)  # ... and it did not matter


# ---- Voronoi polygons -------------------------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(P=positions)
def test_voronoi_cells_tile_the_square_and_contain_their_centroid(P):
    cells = C.voronoi_cells(P)
    areas = [C.polygon_moments(c)[0] for c in cells]
    assert sum(areas) == pytest.approx(1.0, abs=1e-9)
    for i, c in enumerate(cells):
        area, first, _ = C.polygon_moments(c)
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
        assert sum(C.polygon_moments(c)[0] for c in C.voronoi_cells(P)) == pytest.approx(1.0)


def test_polygon_moments_of_unit_square_and_triangle():
    area, first, second = C.polygon_moments(C.UNIT_SQUARE)
    assert (area, *first, *second) == pytest.approx((1.0, 0.5, 0.5, 1 / 3, 1 / 3))
    tri = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    assert C.polygon_moments(tri)[0] == pytest.approx(0.5)
    assert C.polygon_moments(tri)[1] == pytest.approx([1 / 6, 1 / 6])


def test_polygon_rule_is_exact_for_polynomials():
    poly = np.array([[0.1, 0.2], [0.7, 0.1], [0.9, 0.6], [0.4, 0.9], [0.05, 0.5]])
    pts, w = polygon_rule(poly, order=8)
    area, first, second = C.polygon_moments(poly)
    assert w.sum() == pytest.approx(area, rel=1e-13)
    assert w @ pts == pytest.approx(first, rel=1e-13)
    assert w @ pts ** 2 == pytest.approx(second, rel=1e-13)


def test_gaussian_density_integrates_to_one():
    pts, w = polygon_rule(C.UNIT_SQUARE, order=12)
    assert w @ PAPER(pts) == pytest.approx(1.0, rel=1e-10)


def test_grid_density_file(tmp_path):
    values = np.ones((4, 8))
    values[:2] = 3.0  # the lower half (rows at small y) is three times as dense
    np.save(tmp_path / "d.npy", values)
    d = load_grid(tmp_path / "d.npy")
    assert d(np.array([[0.5, 0.25], [0.5, 0.75]])).tolist() == [1.5, 0.5]
    np.save(tmp_path / "bad.npy", -values)
    with pytest.raises(ValueError, match="bad.npy"):
        load_grid(tmp_path / "bad.npy")
    with pytest.raises(ValueError, match="not found"):
        load_grid(tmp_path / "missing.npy")


# ---- dynamics ---------------------------------------------------------------------------


@pytest.mark.parametrize("law", [C.Law("mixing", -1.0, 20.0), C.Law("mixing", -4.0, 20.0),
                                 C.Law("voronoi", -math.inf, 10.0)])
@settings(max_examples=5, deadline=None)
@given(P=positions)
def test_cost_never_increases_at_a_small_gain(law, P, gauss60):
    H = [C.cost(P, law, gauss60)]
    for _ in range(15):
        P = C.integrate(P, C.all_controls(P, law, gauss60), 0.02, math.inf)
        H.append(C.cost(P, law, gauss60))
    assert all(b <= a + 1e-12 for a, b in zip(H, H[1:]))


def test_integrate_limits_speed_and_stays_in_square():
    p = C.integrate(np.array([[0.99, 0.5], [0.5, 0.5]]), np.array([[10.0, 0.0], [0.3, 0.4]]), 0.1, 1.0)
    assert p[0].tolist() == [1.0, 0.5]
    assert np.linalg.norm(p[1] - 0.5) == pytest.approx(0.05)


def test_one_robots_integrate_is_the_swarms_to_the_bit():
    # integrate of a (2,) step runs in plain floats (a robot's tick calls it); it must give
    # exactly the (n, 2) numpy path's result, edge cases included: no motion, a speed or reach
    # cap that binds, NaN and infinite caps, a step out of Q, a -0.0 coordinate.
    rng = np.random.default_rng(3)
    cases = [((0.5, 0.5), (0.0, 0.0), 0.1, math.inf, math.inf),
             ((0.99, 0.5), (10.0, 0.0), 0.1, 1.0, math.inf),
             ((0.01, 0.2), (-3.0, 1e-3), 0.1, math.inf, 0.05),
             ((-0.0, 0.3), (-0.0, 0.1), 0.1, math.inf, 0.0),
             ((0.3, 0.3), (0.2, -0.1), 0.1, math.inf, math.nan),
             ((0.3, 0.3), (0.2, -0.1), 0.1, math.nan, 1.0),
             ((0.3, 1.0), (0.0, 5.0), 0.05, 0.5, 0.01)]
    for _ in range(2000):
        cases.append((tuple(rng.uniform(0, 1, 2)), tuple(rng.normal(0, rng.choice([0.01, 1, 30]), 2)),
                      0.1, rng.choice([math.inf, 0.2, 1.0]), rng.choice([math.inf, 0.0, rng.uniform(0, 0.1)])))
    for p, u, dt, speed, reach in cases:
        p, u = np.array(p), np.array(u)
        one = C.integrate(p, u, dt, speed, reach)
        swarm = C.integrate(p[None], u[None], dt, speed, np.array([reach]))[0]
        # and the numpy formula on the (2,) arrays themselves, as integrate computed it before
        step = np.sqrt((u * u).sum(axis=-1, keepdims=True)) * dt
        longest = np.minimum(speed * dt, np.asarray(reach, float)[..., None])
        with np.errstate(divide="ignore", invalid="ignore"):
            scale = np.where(step > longest, longest / step, 1.0)
        before = np.clip(p + u * scale * dt, 0.0, 1.0)
        assert one.shape == (2,) and one.dtype == float
        assert one.tobytes() == swarm.tobytes() == before.tobytes(), (p, u, dt, speed, reach)


def test_full_knowledge_controls_are_each_robots_finish_to_the_bit(gauss60):
    # full_knowledge_controls finishes every robot's control in numpy over the swarm; each must
    # be what _finish gives for that robot's mass and moment, bit for bit (both steps).
    P = np.random.default_rng(4).uniform(size=(40, 2))
    P[5] = P[6]  # twins: one of them has an empty cell
    for step in ("gradient", "lloyd"):
        law = C.Law("voronoi", -math.inf, gain=3.0, step=step)
        mass, first = C._moments(P, law, gauss60)
        for i, got in enumerate(C.full_knowledge_controls(P, law, gauss60)):
            want = C._finish(law, P[i], mass[i], first[i])
            assert got.u.tobytes() == want.u.tobytes() and got.centroid.tobytes() == want.centroid.tobytes()
            assert (got.mass, got.residual, got.reach) == (want.mass, want.residual, want.reach)


def test_cells_integrals_gauss_rule_is_the_interleaved_formula_to_the_bit():
    # cells_integrals evaluates the Gauss rule on x and y apart; it must give exactly what the
    # same rule on (triangles, points, 2) arrays gives (its form before), cells of 1-300 robots.
    for n, seed in ((1, 0), (7, 1), (60, 2), (300, 3)):
        P = np.random.default_rng(seed).uniform(0, 0.3 if seed == 2 else 1.0, size=(n, 2))
        cells = C.tessellate(P)
        X, Y, cnt = cells.x, cells.y, cells.count
        fans = np.maximum(cnt - 2, 0)
        cell = np.repeat(np.arange(n), fans)
        t = np.arange(len(cell)) - np.repeat(np.cumsum(fans) - fans, fans) + 1
        a = np.column_stack([X[cell, 0], Y[cell, 0]])
        e1 = np.column_stack([X[cell, t], Y[cell, t]]) - a
        e2 = np.column_stack([X[cell, t + 1], Y[cell, t + 1]]) - a
        ref, rw = polygon_rule(C.REFERENCE_TRIANGLE, PAPER.polygon_order)
        twice_area = np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
        pts = a[:, None, :] + ref[None, :, :1] * e1[:, None, :] + ref[None, :, 1:] * e2[:, None, :]
        w = twice_area[:, None] * rw[None, :] * PAPER(pts.reshape(-1, 2)).reshape(len(cell), -1)
        d = pts - P[cell][:, None, :]
        mass = np.bincount(cell, w.sum(axis=1), minlength=n)
        first = np.column_stack([np.bincount(cell, (w * pts[..., k]).sum(axis=1), minlength=n)
                                 for k in range(2)])
        cost = 0.5 * np.bincount(cell, (w * (d * d).sum(axis=2)).sum(axis=1), minlength=n)
        for got, want in zip(C.cells_integrals(cells, P, PAPER), (mass, first, cost)):
            assert got.tobytes() == want.tobytes()


def test_potential_equilibrium_spacing():
    p = np.array([[0.4, 0.5], [0.6, 0.5]])
    law = C.Law("potential", gain=0.05)
    grid = Grid(10, UNIFORM)
    for _ in range(400):
        p = C.integrate(p, C.all_controls(p, law, grid), 0.1, 0.25)
    assert np.linalg.norm(p[0] - p[1]) == pytest.approx(1 / 3, abs=1e-6)
    assert C.potential_velocity(np.zeros(2), np.array([[1 / 3, 0.0]])) == pytest.approx([0.0, 0.0])


def test_initial_positions_are_seeded():
    a = C.initial_positions(5, 7, "random")
    assert np.array_equal(a, C.initial_positions(5, 7, "random"))
    assert not np.array_equal(a, C.initial_positions(5, 8, "random"))
    assert (C.initial_positions(5, 7, "corner") <= 0.25).all()


def test_coincident_robots_split_their_cell_by_id_the_same_in_both_functions(gauss60):
    """Issue 9: coincident robots split the cell they share along the horizontal line through
    their point, the lowest id below and the highest above (any in between get the line),
    and the per-robot cell, told which neighbours have lower ids, is the same cell.

    Robots 0, 2 and 3 stand at (0.3, 0.4), robot 1 at (0.7, 0.6): the shared cell is
    2x + y <= 1.5 in Q, of area 1/2, of which 0.26 lies below y = 0.4 and 0.24 above."""
    P = np.array([[0.3, 0.4], [0.7, 0.6], [0.3, 0.4], [0.3, 0.4]])
    cells = C.voronoi_cells(P)
    areas = [C.polygon_moments(c)[0] for c in cells]
    assert areas == pytest.approx([0.26, 0.5, 0.0, 0.24], abs=1e-12)
    law = C.Law("voronoi", -math.inf)
    reference = C.full_knowledge_controls(P, law, gauss60)
    for i in range(len(P)):
        others = np.delete(P, i, axis=0)  # in id order: the first i have lower ids
        alone = C.voronoi_cell(P[i], others, before=i)
        assert C.polygon_moments(alone)[0] == pytest.approx(areas[i], abs=1e-12)
        assert np.allclose(C.polygon_moments(alone)[1], C.polygon_moments(cells[i])[1], atol=1e-12)
        u = C.robot_control(P[i], others, law, gauss60, before=i).u
        assert np.allclose(u, reference[i].u, atol=1e-12)
    # the two outer twins are driven apart, not kept together
    assert reference[0].u[1] < 0 < reference[3].u[1]
