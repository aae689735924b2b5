"""Scenario tests of the reference simulator, through its Python API and through the CLI."""

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from swarm_emulator.agent.density import Gaussians, polygon_rule
from swarm_emulator.agent.control import UNIT_SQUARE
from swarm_emulator.experiments import config as C
from swarm_emulator.experiments.sim import simulate
from helpers import GRID3, swarm_cli

CONFIGS = Path(__file__).parent.parent / "experiments" / "configs"


def swarm(*args, cwd=None):
    return subprocess.run(swarm_cli(*args), capture_output=True,
                          text=True, cwd=cwd, timeout=300)


def _run(tmp_path, overrides):
    cfg = C.load(None, overrides)
    out = tmp_path / "run"
    out.mkdir()
    return cfg, simulate(cfg, out)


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
    events = [json.loads(x) for x in (tmp_path / "run" / "events.jsonl").read_text().splitlines()]
    assert [(e["event"], e["robot"]) for e in events if "robot" in e] == [
        ("failure_injected", 1), ("failure_injected", 4), ("failure_detected", 1), ("failure_detected", 4)]


def test_same_seed_same_trace(tmp_path):
    for name in ("a", "b", "c"):
        seed = 5 if name == "c" else 4
        assert swarm("sim", "--set", "run.duration_s=3", "--set", f"swarm.seed={seed}",
                     "--out", str(tmp_path / name)).returncode == 0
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
    s = json.loads((out / "summary.json").read_text())
    assert s["converged"] and s["H_final"] < s["H_initial"] and len(s["final_positions"]) == 10
    for key in ("H_initial", "H_final", "converged", "t_converged", "final_positions", "alive",
                "sent", "delivered", "dropped_loss", "dropped_range"):
        assert key in s
    assert C.load(out / "config.toml") == C.load()
    header = (out / "metrics.csv").read_text().splitlines()[0].split(",")
    assert header[:3] == ["t", "H_alpha", "n_alive"]


@pytest.mark.parametrize("path", sorted(CONFIGS.glob("*.toml")), ids=lambda p: p.stem)
def test_every_shipped_config_runs_end_to_end(path, tmp_path):
    r = swarm("sim", str(path), "--out", str(tmp_path / "run"))
    assert r.returncode == 0, r.stderr
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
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

