"""Scenario tests of the reference simulator, through its Python API and through the CLI."""

import subprocess
from pathlib import Path

import numpy as np
import pytest

from swarm_emulator.agent import control
from swarm_emulator.agent.density import Gaussians, Grid, polygon_rule
from swarm_emulator.agent.voronoi import UNIT_SQUARE
from swarm_emulator.experiments import config as C
from swarm_emulator.experiments.run.sim import simulate
from swarm_emulator.supervisor.records import read_events, read_metrics, read_summary, read_trajectories
from helpers import GRID3, swarm_cli

CONFIGS = Path(__file__).parent.parent / "experiments" / "configs"


def swarm(*args, cwd=None):
    return subprocess.run(swarm_cli(*args), capture_output=True,
                          text=True, cwd=cwd, timeout=300)


def _run(tmp_path, overrides, name="run"):
    cfg = C.load(None, overrides)
    out = tmp_path / name
    out.mkdir()
    return cfg, simulate(cfg, out)


def _final(s) -> np.ndarray:
    return np.array([s["final_positions"][str(i)] for i in s["alive"]])


def H_minus_one(P, centers=((0.2, 0.2), (0.8, 0.8)), variance=0.2, prior_w=None, n=1000) -> float:
    """H_alpha for alpha = -1 by the definition, independently of the package: the midpoint rule
    on n x n cells of Q, g = (sum_j f_j^-1 + w^-1)^-1 with f_j = |q - p_j|^2 / 2, phi the sum of
    isotropic Gaussians normalised on Q (by the same quadrature). The integrand is smooth (g ~ f_i
    near p_i), so the error is O(1/n^2): at n = 1000, 1e-4 of that of the 100 x 100 grid."""
    P = np.asarray(P, float)
    x = (np.arange(n) + 0.5) / n
    H = mass = 0.0
    for rows in np.array_split(x, 10):  # 1e5 points at a time
        X, Y = np.meshgrid(x, rows)
        q = np.column_stack([X.ravel(), Y.ravel()])
        phi = sum(np.exp(-((q - c) ** 2).sum(axis=1) / (2 * variance)) for c in centers)
        f = 0.5 * ((q[None] - P[:, None]) ** 2).sum(axis=2)
        total = (1.0 / f).sum(axis=0) + (0.0 if prior_w is None else 1.0 / prior_w)
        H += (phi / total).sum()
        mass += phi.sum()
    return H / mass


def test_voronoi_reaches_the_exact_3x3_grid(tmp_path):
    start = GRID3 + np.random.default_rng(0).uniform(-0.06, 0.06, GRID3.shape)
    _, s = _run(tmp_path, ["swarm.n_robots=9", 'control.law="voronoi"', "control.gain=20",
                           'environment.density="uniform"', f"swarm.initial={start.tolist()}",
                           "run.tolerance=1e-5", "run.duration_s=200"])
    assert s["converged"]
    final = np.array([s["final_positions"][str(i)] for i in range(9)])
    # The bound is 0.005; what is left here (~1e-3) is not a quadrature floor but the
    # stopping rule meeting a soft collective mode of the grid, which H hardly feels:
    assert np.abs(final - GRID3).max() < 0.005
    assert s["H_final"] == pytest.approx(1 / 108, rel=1e-5)


def test_alpha_one_is_consensus_at_the_weighted_centroid(tmp_path):
    cfg, s = _run(tmp_path, ["control.alpha=1.0", "control.gain=5", "swarm.n_robots=6",
                             "environment.gaussians=[{center = [0.3, 0.65], variance = 0.05}]"])
    assert s["converged"]
    density = Gaussians([(0.3, 0.65)], [0.05], [1.0])
    pts, w = polygon_rule(UNIT_SQUARE, order=30)
    centroid = (w * density(pts)) @ pts / (w @ density(pts))
    final = np.array(list(s["final_positions"].values()))
    # the tolerance is the grid's midpoint-rule error at resolution 100, O(h^2)
    assert np.abs(final - centroid).max() < 2e-4


def test_two_robots_under_the_potential_field_settle_at_one_third(tmp_path):
    _, s = _run(tmp_path, ['control.law="potential"', "control.gain=0.05", "swarm.n_robots=2",
                           "swarm.initial=[[0.3, 0.4], [0.45, 0.5]]", "run.tolerance=1e-5"])
    a, b = (np.array(p) for p in s["final_positions"].values())
    assert np.linalg.norm(a - b) == pytest.approx(1 / 3, abs=1e-4)


def test_cost_falls_and_crashed_robots_are_gone(tmp_path):
    _, s = _run(tmp_path, ['failures=[{at_s = 2.0, robots = [1, 4], mode = "crash"}]',
                           "run.duration_s=20"])
    assert s["alive"] == [0, 2, 3, 5, 6, 7, 8, 9] and set(s["final_positions"]) == {
        str(i) for i in s["alive"]}
    events = read_events(tmp_path / "run" / "events.jsonl")
    assert [(e["event"], e["robot"]) for e in events if "robot" in e] == [
        ("failure_injected", 1), ("failure_injected", 4), ("failure_detected", 1), ("failure_detected", 4)]
    m = read_metrics(tmp_path / "run" / "metrics.csv")
    before, after = m["t"] <= 2.0 + 1e-9, m["t"] > 2.0 + 1e-9
    assert (m["n_alive"][before] == 10).all() and (m["n_alive"][after] == 8).all()
    # The survivors keep the crashed robots' last poses until network.staleness_s (1 s) has
    # passed since they heard them: at the tick of t = 1.9 + 5 ms, so they forget them at the
    # tick of t = 3.0. From the positions sampled at 3.0 on, they are eight robots that hear
    # each other, exactly what a fresh run of eight from those positions is.
    traj = read_trajectories(tmp_path / "run" / "trajectories.csv")
    forgot = 3.0
    start = [traj[i][np.isclose(traj[i][:, 0], forgot)][0, 1:].tolist() for i in s["alive"]]
    ref_cfg, ref = _run(tmp_path, ["swarm.n_robots=8", f"swarm.initial={start}",
                                   f"run.duration_s={20 - forgot}"], name="survivors")
    # losing robots raises H (for alpha < 0, g_alpha grows when terms of its sum go) ...
    assert m["H_alpha"][after][0] > m["H_alpha"][before][-1]
    # ... and once the survivors know who is left they descend it, step by step
    H = m["H_alpha"][m["t"] >= forgot - 1e-9]
    assert H[0] == pytest.approx(ref["H_initial"], rel=1e-12)
    assert (np.diff(H) <= 1e-12 * H[0]).all() and s["H_final"] < H[0]
    # Both runs take the same steps on the same numbers (the positions go through
    # trajectories.csv as repr, exactly), so they agree to rounding; 1e-9 allows for a
    # different summation order, nothing more.
    assert s["t_end"] == pytest.approx(forgot + ref["t_end"])
    assert s["H_final"] == pytest.approx(ref["H_final"], rel=1e-9)
    assert np.abs(_final(s) - _final(ref)).max() < 1e-9


def test_same_seed_same_trace(tmp_path):
    # one run by the CLI, two in this process: a trace does not depend on the process either
    assert swarm("sim", "--set", "run.duration_s=3", "--set", "swarm.seed=4", "--out", str(tmp_path / "a")).returncode == 0
    for name, seed in (("b", 4), ("c", 5)):
        (tmp_path / name).mkdir()
        simulate(C.load(None, ["run.duration_s=3", f"swarm.seed={seed}"]), tmp_path / name)
    read = lambda n, f: (tmp_path / n / f).read_bytes()  # noqa: E731
    assert read("a", "metrics.csv") == read("b", "metrics.csv")
    assert read("a", "trajectories.csv") == read("b", "trajectories.csv")
    assert read("a", "trajectories.csv") != read("c", "trajectories.csv")


def test_default_cli_run_reproduces_figure_5_and_writes_every_file(tmp_path):
    r = swarm("sim", "--out", str(tmp_path / "fig5"))
    assert r.returncode == 0, r.stderr
    out = tmp_path / "fig5"
    for f in ("config.toml", "summary.json", "metrics.csv", "events.jsonl", "recording.rrd",
              "trajectories.png", "cost.png", "trajectories.csv"):
        assert (out / f).stat().st_size > 0, f
    s = read_summary(out)
    assert s["converged"] and s["H_final"] < s["H_initial"] and len(s["final_positions"]) == 10
    for key in ("H_initial", "H_final", "converged", "t_converged", "final_positions", "alive",
                "sent", "delivered", "dropped_loss", "dropped_range"):
        assert key in s
    assert C.load(out / "config.toml") == C.load()
    header = (out / "metrics.csv").read_text().splitlines()[0].split(",")
    assert header[:3] == ["t", "H_alpha", "n_alive"]
    # H_final is H_alpha at the final positions: against the definition on a 1000 x 1000 grid.
    # The run's 100 x 100 midpoint rule errs by (h^2 / 24) int Laplacian(g phi) + O(h^4), with
    # h = 1/100: measured -1.36e-4 relative here (against 2000 x 2000; the 1000 x 1000 reference
    # is itself 1.4e-6 off). 3e-4 is that with a factor 2 of margin, and far below what a wrong
    # alpha would give (-2: +0.78 relative).
    assert s["H_final"] == pytest.approx(H_minus_one(_final(s)), rel=3e-4)


def test_a_prior_bounds_the_cost_and_changes_where_the_robots_settle(tmp_path):
    # footprints of radius sqrt(2 w) ~ 0.08 make the cell masses small and the raw gradient
    # slow; the Lloyd step goes to the centroids whatever the mass. It descends H_alpha too:
    # g_alpha is concave in f for alpha <= 1, so each step minimises an upper bound of H.
    w = 0.003
    cfg, s = _run(tmp_path, [f"control.prior_w={w}", 'control.step="lloyd"', "control.gain=3"])
    assert s["converged"]
    H = read_metrics(tmp_path / "run" / "metrics.csv")["H_alpha"]
    assert (np.diff(H) <= 1e-12 * H[0]).all() and H[-1] < H[0]
    P = _final(s)
    # the cost is the one with the prior: g <= w pointwise and int phi = 1, so H <= w; and it
    # is the definition's (tolerance as in the figure-5 test above)
    assert s["H_final"] < w
    assert s["H_final"] == pytest.approx(H_minus_one(P, prior_w=w), rel=3e-4)
    # and the robots went where the law with the prior drives them, not where the law without
    # it would: every one within run.tolerance of its centroid with the prior (the stopping
    # rule), while without it the centroids are more than ten times that far
    grid = Grid(cfg.environment.resolution, Gaussians([(0.2, 0.2), (0.8, 0.8)], [0.2, 0.2], [1.0, 1.0]))
    residual = lambda law: max(c.residual for c in control.full_knowledge_controls(P, law, grid))  # noqa: E731
    assert residual(control.Law("mixing", -1.0, prior_w=w)) <= cfg.run.tolerance
    assert residual(control.Law("mixing", -1.0)) > 10 * cfg.run.tolerance


def test_robots_gather_where_a_grid_density_has_its_mass(tmp_path):
    raster = np.zeros((4, 4))
    raster[2:, 2:] = 1.0  # all mass in the quadrant x, y > 1/2 (row 0 is at y = 0)
    np.save(tmp_path / "quadrant.npy", raster)
    _, s = _run(tmp_path, ["swarm.n_robots=6", 'environment.density="grid"',
                           f'environment.grid_file="{tmp_path / "quadrant.npy"}"'])
    assert s["converged"] and s["H_final"] < 0.2 * s["H_initial"]
    # phi = 0 outside the quadrant, so each robot's pull is towards a phi-weighted mean of
    # points inside it (a convex set): every robot ends there, none is left outside
    assert (_final(s) > 0.5).all(), _final(s)


def test_the_lloyd_step_reaches_the_same_optimum_in_fewer_steps(tmp_path):
    # The Lloyd step u = k (C_i - p_i) has the gradient step's fixed points (F_i - M_i p_i = 0 is
    # C_i = p_i); k dt = 1 is Lloyd's iteration, a jump to the centroid (within the speed limit).
    # A tight tolerance takes both close to the optimum, where they can be compared.
    tight = ["run.tolerance=1e-4", "run.duration_s=200"]
    _, grad = _run(tmp_path, tight, name="gradient")
    _, lloyd = _run(tmp_path, [*tight, 'control.step="lloyd"', "control.gain=10"], name="lloyd")
    assert grad["converged"] and lloyd["converged"]
    assert lloyd["steps"] < grad["steps"] / 2
    # the same configuration, up to which robot takes which place (measured: 1.5e-6 relative in
    # H, 2e-3 in position; each run stops with its robots up to tolerance / (k M_i) from it)
    assert lloyd["H_final"] == pytest.approx(grad["H_final"], rel=1e-5)
    a, b = _final(grad), _final(lloyd)
    nearest = np.linalg.norm(a[:, None] - b[None], axis=2)
    assert nearest.min(axis=1).max() < 0.01 and nearest.min(axis=0).max() < 0.01


@pytest.mark.parametrize("path", sorted(CONFIGS.glob("*.toml")), ids=lambda p: p.stem)
def test_every_shipped_config_runs_end_to_end(path, tmp_path):
    r = swarm("sim", str(path), "--out", str(tmp_path / "run"))
    assert r.returncode == 0, r.stderr
    s = read_summary(tmp_path / "run")
    assert s["converged"], f"{path.name} did not converge by t = {s['t_end']}"
    if path.stem.startswith("fig6") and "voronoi" in path.stem:
        assert s["H_final"] == pytest.approx(1 / 108, rel=0.005)
    if path.stem.endswith("consensus"):
        final = np.array(list(s["final_positions"].values()))
        assert np.ptp(final, axis=0).max() < 1e-2


def test_cli_errors_are_one_line_and_name_the_key(tmp_path):
    r = swarm("sim", "--set", "network.loss=-1")
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0 and "network.loss" in r.stderr
    r = swarm("sim", str(tmp_path / "nope.toml"))
    assert r.returncode == 2 and "nope.toml" in r.stderr
    (tmp_path / "used").mkdir()
    (tmp_path / "used" / "x").write_text("keep me")
    r = swarm("sim", "--out", str(tmp_path / "used"))
    assert r.returncode == 2 and "not an empty directory" in r.stderr
    assert (tmp_path / "used" / "x").read_text() == "keep me"



@pytest.mark.parametrize("network", [
    ["network.range=0.3"],  # ideal: batches, out-of-range counted in bulk
    ['network.topology="full"', "network.latency_ms=150"],  # batches two ticks deep
    ["network.range=0.4", "network.loss=0.3", "network.latency_ms=20", "network.jitter_ms=10"],
    ['network.topology="graph"', "network.edges=[[0, 1], [1, 2], [2, 3], [3, 0], [4, 5]]"],
    ['network.topology="full"', 'control.law="voronoi"'],  # one tessellation, views by bytes
], ids=["ideal-range", "latency", "lossy-range", "graph", "voronoi-full"])
def test_bulk_delivery_gives_the_run_directory_of_one_offer_per_pose(tmp_path, network):
    # The simulator's vectorised delivery (range for all pairs at once, batches on a
    # deterministic link) against every pose offered to every receiver one by one, as robot
    # processes do: the same rows, byte for byte (a crash included, so that robots leave, and a
    # robot gone silent, so that the senders are not the receivers).
    cfg = C.load(None, ["swarm.n_robots=6", "run.duration_s=2.5", *network,
                        'failures=[{at_s = 1.0, robots = [2], mode = "crash"}, '
                        '{at_s = 1.5, robots = [4], mode = "silent"}]'])
    for name, bulk in (("bulk", True), ("each", False)):
        (tmp_path / name).mkdir()
        simulate(cfg, tmp_path / name, bulk=bulk)
    for f in ("metrics.csv", "trajectories.csv", "summary.json", "events.jsonl"):
        assert (tmp_path / "bulk" / f).read_bytes() == (tmp_path / "each" / f).read_bytes(), f
    s = read_summary(tmp_path / "bulk")
    assert s["delivered"] > 0 and (s["dropped_range"] > 0) == ("full" not in network[0])


@pytest.mark.parametrize("n, network, batched", [
    (12, [], "some"),  # all but while robots know the crashed ones, or the silent one
    (12, ["network.latency_ms=150"], "few"),  # views a tick old: only at t = 0, before any move
    (30, ["network.range=0.3"], "some"),  # robots that know every robot that could cut their cell
    (30, ["network.range=0.35", "network.loss=0.05"], "some"),  # ... and what loss left them
], ids=["ideal", "latency", "range", "lossy-range"])
def test_voronoi_steps_from_one_tessellation_are_each_robots_own(tmp_path, monkeypatch, n, network,
                                                                 batched):
    # Robots whose view has their cell of the whole swarm (they know the whole swarm where it
    # is, or every robot within twice their cell's farthest vertex) take their Voronoi step
    # from one shared tessellation; every robot computing its own cell gives the same run to
    # rounding, where a robot given a step it should not have would leave it far behind. A
    # crash is included: for a tick the survivors still know the crashed robots' last poses,
    # and after staleness_s their views are again the whole (smaller) swarm; and a robot that
    # goes silent, still moving, where the others last heard it.
    calls = {"n": 0}
    own_step = control.robot_control

    def counted(*a, **k):
        calls["n"] += 1
        return own_step(*a, **k)

    monkeypatch.setattr(control, "robot_control", counted)
    cfg = C.load(None, [f"swarm.n_robots={n}", 'control.law="voronoi"', "control.gain=4",
                        "run.duration_s=3", "run.tolerance=1e-12", *network,
                        'failures=[{at_s = 1.0, robots = [2, 7], mode = "crash"}, '
                        '{at_s = 2.0, robots = [4], mode = "silent"}]'])
    runs, steps = {}, {}
    for name, batch in (("batch", True), ("each", False)):
        (tmp_path / name).mkdir()
        calls["n"] = 0
        runs[name] = simulate(cfg, tmp_path / name, batch=batch)
        steps[name] = calls["n"]
    a, b = (read_trajectories(tmp_path / name / "trajectories.csv") for name in ("batch", "each"))
    assert a.keys() == b.keys()
    moved = 0.0
    for i in a:
        np.testing.assert_allclose(a[i], b[i], rtol=0, atol=1e-12)
        moved = max(moved, float(np.abs(a[i][-1, 1:] - a[i][0, 1:]).max()))
    assert moved > 0.01  # they did move
    assert runs["batch"]["H_final"] == pytest.approx(runs["each"]["H_final"], rel=1e-12)
    share = 1 - steps["batch"] / steps["each"]  # of the steps, those taken from the batch
    assert {"few": 0 < share < 0.1, "some": 0.1 < share < 0.9}[batched], share


def test_batched_controls_taken_as_they_are_are_those_laws_checked_returns_as_they_are():
    # The simulator tests a tick's batched controls at once and hands a robot those that
    # laws.checked would return unchanged; every other goes through checked itself.
    import math

    from swarm_emulator.agent import laws
    from swarm_emulator.experiments.run.sim import _plainly_usable

    C_ = control.Control
    nan2 = np.full(2, np.nan)
    controls = [C_(np.array([0.1, -0.2]), 1.0, nan2, 0.01, 0.01),
                C_(np.array([0.1, -0.2]), 1.0, nan2, math.nan, math.nan),  # reach NaN: rebuilt
                C_(np.array([0.1, -0.2]), 1.0, nan2, math.nan, math.inf),  # no target point
                C_(np.array([math.nan, 0.0]), 1.0, nan2, 0.01, 0.01),
                C_(np.array([2e9, 0.0]), 1.0, nan2, 0.01, 0.01),
                C_(np.array([0.1, 0.2], np.float32), 1.0, nan2, 0.01, 0.01),  # converted
                C_(np.array([0.1, 0.2]), 1.0, nan2, -1.0, 0.01),
                C_(np.array([0.1, 0.2]), 1.0, nan2, 0.01, -1.0),
                C_(np.array([0.1, 0.2, 0.3]), 1.0, nan2, 0.01, 0.01),
                (np.array([0.1, 0.2]), 0.01), None]
    usable = _plainly_usable(controls)
    assert usable == {0, 2}
    for k in usable:
        assert laws.checked(controls[k]) is controls[k]


@pytest.mark.parametrize("network", [
    ["network.range=0.3", "network.latency_ms=150"],  # handed over: sets change as robots move
    ["network.range=0.3", "network.loss=0.2"],  # pose by pose
])
def test_the_neighbours_recorded_from_the_swarms_tables_are_each_robots_own(tmp_path, monkeypatch,
                                                                            network):
    # The simulator reads every robot's used neighbours off the swarm's tables at each sample,
    # handing an unchanged set over as the same array: each must be what the robot itself
    # says it uses, through moves in and out of range, a crash and the staleness that follows
    from swarm_emulator.experiments.run import sim as sim_mod

    seen = {"samples": 0, "changed": 0}
    used = sim_mod._Simulation._used

    def checked(self):
        out = used(self)
        assert out.keys() == self.robots.keys()
        for i, ids in out.items():
            np.testing.assert_array_equal(ids, self.robots[i].used_ids())
        seen["samples"] += 1
        seen["changed"] += sum(1 for i, ids in out.items() if ids is not seen.get(i))
        seen.update(out)
        return out

    monkeypatch.setattr(sim_mod._Simulation, "_used", checked)
    cfg = C.load(None, ["swarm.n_robots=15", "run.duration_s=3", 'control.law="voronoi"',
                        "control.gain=4", *network,
                        'failures=[{at_s = 1.0, robots = [3], mode = "crash"}]'])
    simulate(cfg, tmp_path)
    assert seen["samples"] == 31 and seen["changed"] > 15  # sets did change after the first


def test_a_view_that_forgets_a_robot_at_its_tick_takes_no_batched_control(tmp_path):
    # Everyone is pinned at x = 1 and still, so every table holds every robot where it is; then
    # robot 2 goes silent (still where it was) and at staleness_s the others forget it in
    # their tick's staleness pass, one after the other: each must then take its own step, at
    # the same tick as when every robot computes its own.
    import lawbook

    cfg = C.load(None, ["swarm.n_robots=5", 'control.law="lawbook:Headcount"', "control.max_speed=1",
                        "network.staleness_s=0.55", "run.duration_s=3", 'network.topology="full"',
                        'failures=[{at_s = 1.5, robots = [2], mode = "silent"}]'])
    forgot = {}
    for name, batch in (("batch", True), ("each", False)):
        lawbook.Headcount.calls.clear()
        (tmp_path / name).mkdir()
        simulate(cfg, tmp_path / name, batch=batch)
        forgot[name] = {i: min(t for j, t, k in lawbook.Headcount.calls if j == i and k == 3)
                        for i in (0, 1, 3, 4)}
    assert forgot["batch"] == forgot["each"] and set(forgot["each"].values()) == {2.0}
