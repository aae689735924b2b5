"""A law is a class the scenario names: the protocol, what bad user code gets, user densities."""

import collections
import json
import math
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from helpers import swarm_cli
from swarm_emulator.agent import control, laws
from swarm_emulator.agent.density import Grid, UserDensity, density_from_config
from swarm_emulator.agent.logic import RobotLogic
from swarm_emulator.experiments import config
from swarm_emulator.experiments.run import sim
from swarm_emulator.netmodel import wire
from swarm_emulator.supervisor.records import read_events, read_metrics

HERE = Path(__file__).parent


def short(*overrides, n=5, duration=4):
    return config.load(None, [f"swarm.n_robots={n}", f"run.duration_s={duration}",
                              "environment.resolution=40", *overrides])


# ---- the protocol and the built-in laws ------------------------------------------------------


@pytest.mark.parametrize("law, alpha", [("mixing", "-1.0"), ("mixing", "-3.0"), ("voronoi", "-1.0"),
                                        ("potential", "-1.0"), ("mixing", "2.0")])
def test_the_built_in_laws_are_registered_names_of_the_same_protocol(law, alpha):
    cfg = short(f'control.law="{law}"', f"control.alpha={alpha}")
    built = laws.make_law(cfg)
    grid = Grid(40, density_from_config(cfg.environment))
    P = control.initial_positions(6, 3, "random")
    ids = np.arange(1, 6)
    view = laws.View(0, 1.0, 0.1, P[0], ids, P[1:], np.zeros(5), grid)
    got = laws.checked(built.control(view))
    want = control.robot_control(P[0], P[1:], control.law_from_config(cfg.control), grid)
    assert got.u.tolist() == want.u.tolist() and got.residual == want.residual
    assert built.cost(P, grid) == control.cost(P, control.law_from_config(cfg.control), grid)
    # only the Voronoi law offers the batched path, and it is each robot's own step
    assert callable(getattr(built, "control_all", None)) == (law == "voronoi")


def test_a_view_lists_what_the_robot_heard_read_only_with_ages_since_sending():
    cfg = short('control.law="lawbook:Recorder"', "network.latency_ms=50", n=3)
    laws_seen = __import__("lawbook").Recorder.views
    laws_seen.clear()
    robot = RobotLogic(cfg, 1, 0.0)
    robot.obey({"cmd": "start", "t": 10.0, "t0": 10.0}, 10.0)
    robot.hear(wire.Pose(2, 1, 10.0, (0.9, 0.8)), 10.01)
    robot.hear(wire.Pose(0, 1, 10.02, (0.1, 0.2)), 10.03)
    robot.take(10.2)
    robot.tick(10.25, 0.1)
    (view,) = laws_seen
    assert view.id == 1 and view.t == pytest.approx(0.25) and view.dt == 0.1
    assert view.neighbour_ids.tolist() == [0, 2]
    assert view.neighbour_positions.tolist() == [[0.1, 0.2], [0.9, 0.8]]
    np.testing.assert_allclose(view.neighbour_ages, [0.23, 0.25])
    for a in (view.position, view.neighbour_ids, view.neighbour_positions, view.neighbour_ages):
        with pytest.raises(ValueError):
            a[...] = 0  # read-only: a law cannot change what the robot knows


@pytest.mark.parametrize("out, kind", [
    ((np.array([math.nan, 0.0]), 0.1), "nonfinite"),
    ((np.zeros(2), -1.0), "nonfinite"),
    ((np.zeros(3), 0.1), "shape"),
    ("nonsense", "shape"),
    (([0.0, "x"], 0.1), "shape"),
    ((np.array([1e12, 0.0]), 0.1), "speed"),
])
def test_unusable_returns_are_refused_by_kind(out, kind):
    with pytest.raises(laws.LawOutputError) as info:
        laws.checked(out)
    assert info.value.kind == kind


def test_a_tuple_and_a_control_both_drive_a_robot():
    got = laws.checked(([0.1, 0.2], math.nan))
    assert got.u.tolist() == [0.1, 0.2] and math.isnan(got.residual) and got.reach == math.inf
    c = control.Control(np.array([0.1, 0.0]), 1.0, np.zeros(2), 0.5, 0.25)
    assert laws.checked(c) is c


# ---- bad user code: before anything starts ----------------------------------------------------


@pytest.mark.parametrize("law, message", [
    ("nosuchpackage.mod:Law", "control.law: 'nosuchpackage.mod:Law' does not import (ModuleNotFoundError"),
    ("lawbook:NoSuchLaw", "control.law: 'lawbook:NoSuchLaw': module lawbook has no attribute 'NoSuchLaw'"),
    ("lawbook:ring", "control.law: 'lawbook:ring' is not a law"),
    ("lawbook:BrokenConstructor", "control.law: lawbook:BrokenConstructor(params, scenario) raised "
                                  "RuntimeError: no calibration file"),
    ("not a path", "control.law: expected \"mixing\", \"voronoi\", \"potential\", \"estimator\", \"adaptive\" or the path"),
])
def test_a_law_that_cannot_be_built_is_one_line_naming_its_path(law, message):
    with pytest.raises(config.ConfigError) as info:
        short(f'control.law="{law}"')
    assert str(info.value).startswith(message) and "\n" not in str(info.value)


def test_params_are_the_laws_to_check_and_its_errors_name_the_key():
    cfg = short('control.law="lawbook:Centroid"', "control.params.gain=3.5")
    assert cfg.control.params == {"gain": 3.5}
    assert laws.make_law(cfg).gain == 3.5
    assert config.from_dict(config.to_dict(cfg)) == cfg  # config.toml keeps the table
    with pytest.raises(config.ConfigError, match=r"^control.params.gain: must be > 0, got -1.0 "
                                                 r"\(lawbook:Centroid\)$"):
        short('control.law="lawbook:Centroid"', "control.params.gain=-1")
    with pytest.raises(config.ConfigError, match="^control.params.gain: the built-in law 'voronoi' "
                                                 "takes no params"):
        short('control.law="voronoi"', "control.params.gain=1")


def test_the_cli_refuses_a_broken_law_before_any_process_starts(tmp_path):
    out = tmp_path / "run"
    done = subprocess.run(swarm_cli("run", "--out", str(out), "--set", 'control.law="lawbook:Nope"'),
                          capture_output=True, text=True, timeout=60, cwd=HERE)
    assert done.returncode == 2
    assert done.stderr.strip() == ("swarm run: control.law: 'lawbook:Nope': module lawbook has no "
                                   "attribute 'Nope'")
    assert not out.exists()


# ---- bad user code: during a run ---------------------------------------------------------------


@pytest.mark.parametrize("kind, counted", [("raise", "raised"), ("nan", "nonfinite"),
                                           ("shape", "shape"), ("speed", "speed")])
def test_a_law_failing_mid_run_costs_ticks_not_the_run(tmp_path, kind, counted):
    cfg = short('control.law="lawbook:Failing"', "control.params.after_s=1.0",
                f'control.params.kind="{kind}"', n=4, duration=3)
    summary = sim.simulate(cfg, tmp_path)
    assert summary["t_end"] == pytest.approx(3.0) and len(summary["alive"]) == 4
    # ticks at t = 1.0, 1.1, ..., 2.9 failed, for each of the four robots (the run ends at the
    # sample at t = 3, which comes before that instant's tick)
    assert summary["law_errors"] == {k: 4 * 20 if k == counted else 0 for k in laws.ERROR_KINDS}
    errors = [e for e in read_events(tmp_path / "events.jsonl") if e["event"] == "law_error"]
    assert [(e["robot"], e["kind"], e["t"]) for e in errors] == [(i, counted, 1.0) for i in range(4)]
    log = (tmp_path / "logs" / "robot-2.log").read_text()
    assert log.startswith("robot 2: at t = 1.000 s control.law ")
    if kind == "raise":
        assert "Traceback" in log and "ZeroDivisionError: the law divided by zero" in log
    # the robots stayed put from the first failure on
    m = read_metrics(tmp_path / "metrics.csv")
    after = m["t"] > 1.05
    assert (m["max_speed"][after] == 0).all() and (m["max_speed"][~after][1:] > 0).any()


def test_a_law_without_a_residual_never_converges_and_the_summary_says_why(tmp_path):
    summary = sim.simulate(short('control.law="lawbook:Drift"', duration=2), tmp_path)
    assert summary["converged"] is False
    assert "no robot reported a residual" in summary["convergence_note"]
    (tmp_path / "paper").mkdir()
    assert sim.simulate(short(duration=2), tmp_path / "paper")["convergence_note"] is None


def test_a_user_law_runs_in_the_simulator_and_descends_h(tmp_path):
    summary = sim.simulate(short('control.law="lawbook:Centroid"', 'environment.density="uniform"',
                                 "run.tolerance=1e-3", n=9, duration=30), tmp_path)
    assert summary["converged"] and sum(summary["law_errors"].values()) == 0
    assert summary["H_final"] < summary["H_initial"]


# ---- user densities ---------------------------------------------------------------------------


def test_a_user_density_is_normalised_on_q_and_used_everywhere(tmp_path):
    env = short('environment.density="lawbook:ring"', "environment.params.radius=0.25").environment
    phi = density_from_config(env)
    assert isinstance(phi, UserDensity) and env.params == {"radius": 0.25}
    assert Grid(200, phi).weights.sum() == pytest.approx(1.0, rel=1e-4)
    cfg = short('environment.density="lawbook:ring"', 'control.law="voronoi"', n=6, duration=20)
    summary = sim.simulate(cfg, tmp_path)
    # on a ring of radius 0.3 the robots leave the centre and the corners alike
    radii = [math.hypot(x - 0.5, y - 0.5) for x, y in summary["final_positions"].values()]
    assert 0.15 < min(radii) and max(radii) < 0.45


@pytest.mark.parametrize("phi, message", [
    ("lawbook:negative", "environment.density: lawbook:negative gave values that are not finite and >= 0"),
    ("lawbook:scalar", "environment.density: lawbook:scalar gave shape () for 65536 points, not (65536,)"),
    ("lawbook:Centroid", "environment.density: lawbook:Centroid(q, params) raised"),
    ("lawbook:nothing", "environment.density: 'lawbook:nothing': module lawbook has no attribute"),
])
def test_a_broken_density_is_one_line_naming_it(phi, message):
    with pytest.raises(config.ConfigError) as info:
        short(f'environment.density="{phi}"')
    assert str(info.value).startswith(message)


def test_params_reach_a_sweep_axis(tmp_path):
    from swarm_emulator.experiments.studies import sweep

    spec = tmp_path / "s.toml"
    spec.write_text('base = "fig5_voronoi"\nseeds = [0]\n[set]\n"run.duration_s" = 2\n'
                    '"swarm.n_robots" = 4\n"control.law" = "lawbook:Centroid"\n'
                    '[grid]\n"control.params.gain" = [1.0, 4.0]\n')
    rows = sweep.run_sweep(sweep.load_sweep(spec), tmp_path / "out", executor=sweep.Local(1))
    assert [r["control.params.gain"] for r in rows] == [1.0, 4.0]
    saved = [json.loads(json.dumps(config.to_dict(config.load(tmp_path / "out" / r["run_dir"] / "config.toml"))))
             for r in rows]
    assert [s["control"]["params"] for s in saved] == [{"gain": 1.0}, {"gain": 4.0}]


# ---- a user's law in robot processes -----------------------------------------------------------


@pytest.fixture
def lawbook_importable(monkeypatch, no_process_left_behind):
    """Robot processes import ``lawbook`` as they would a user's installed package."""
    monkeypatch.setenv("PYTHONPATH", str(HERE))


@pytest.mark.integration
def test_a_user_law_relayed_agrees_with_the_simulator_on_an_ideal_link(tmp_path, lawbook_importable):
    # (direct robots: examples/spacing's own suite; the relay is the other receiving path)
    from swarm_emulator.experiments.run import runner
    from helpers import NEAR_GRID3_SCENARIO, matches_simulation

    # the emulator's Voronoi comparison, with the user's own law
    cfg = config.load(None, [*NEAR_GRID3_SCENARIO, 'control.law="lawbook:Centroid"', "control.params.gain=4.0"])
    emu = runner.run(cfg, tmp_path / "emu", relay=True)
    matches_simulation(emu, cfg, tmp_path / "sim")
    assert sum(emu["law_errors"].values()) == 0 and emu["law"] == "lawbook:Centroid"


@pytest.mark.integration
def test_each_process_of_a_run_builds_the_law_once(tmp_path, lawbook_importable):
    from swarm_emulator.experiments.run import runner

    builds = tmp_path / "builds"
    cfg = short('control.law="lawbook:Counted"', f'control.params.builds="{builds}"', n=3, duration=2)
    runner.run(cfg, tmp_path / "run", relay=True)
    pids = json.loads((tmp_path / "run" / "pids.json").read_text())
    # this process checked it when it loaded the scenario; each robot and the supervisor
    # built their own; the relay, the router and the fork server never need one
    by_pid = collections.Counter(int(line) for line in builds.read_text().split())
    assert by_pid == {os.getpid(): 1, pids["supervisor"]: 1, **{pids[f"robot {i}"]: 1 for i in range(3)}}
    assert "relay 0" in pids and "fork server" in pids


@pytest.mark.integration
def test_a_law_raising_in_robot_processes_leaves_a_completed_run(tmp_path, lawbook_importable):
    from swarm_emulator.experiments.run import runner

    cfg = short('control.law="lawbook:Failing"', "control.params.after_s=1.0", n=4, duration=4)
    summary = runner.run(cfg, tmp_path)
    assert summary["failed"] is None and summary["alive"] == [0, 1, 2, 3]
    assert summary["t_end"] == pytest.approx(4.0, abs=0.5)
    # each robot failed about 30 ticks (t = 1 .. 4 s at 10 Hz); some may still be in flight
    assert 4 * 20 <= summary["law_errors"]["raised"] <= 4 * 31
    errors = [e for e in read_events(tmp_path / "events.jsonl") if e["event"] == "law_error"]
    assert sorted((e["robot"], e["kind"]) for e in errors) == [(i, "raised") for i in range(4)]
    assert all(1.0 <= e["t"] < 2.5 for e in errors)  # sent at once, not with the next counters
    for i in range(4):
        log = (tmp_path / "logs" / f"robot-{i}.log").read_text()
        assert log.count("Traceback") == 1 and "ZeroDivisionError: the law divided by zero" in log


def test_a_failing_tick_reports_no_residual_so_it_cannot_converge(tmp_path):
    # a tolerance larger than Q, so any residual would do; Failing raises at every tick from
    # after_s = 0.5 s on, before settle_s = 1 s has passed: the robots keep no residual from
    # before, so the run is never called converged on one
    cfg = short('control.law="lawbook:Failing"', "control.params.after_s=0.5", "run.tolerance=2.0",
                n=3, duration=3)
    summary = sim.simulate(cfg, tmp_path)
    assert summary["converged"] is False and summary["law_errors"]["raised"] > 0


def test_a_control_whose_reach_is_not_a_number_is_a_shape_error():
    bad = control.Control(np.zeros(2), 1.0, np.zeros(2), 0.1, None)
    with pytest.raises(laws.LawOutputError) as info:
        laws.checked(bad)
    assert info.value.kind == "shape"
