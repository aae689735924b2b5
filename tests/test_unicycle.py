"""Unicycles: the near-identity map, the exact step, the limits, their runs in both backends."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarm_emulator.agent import dynamics, safety
from swarm_emulator.experiments import config as C
from swarm_emulator.experiments.run.sim import simulate

from helpers import NEAR_GRID3_SCENARIO, csvrows, matches_simulation

from swarm_emulator.supervisor.records import read_events

L = 0.05  # the look-ahead distance of these tests
angles = st.floats(-math.pi, math.pi)
speeds = st.floats(-2.0, 2.0)


@settings(max_examples=200, deadline=None)
@given(speeds, speeds, angles)
def test_the_map_to_v_omega_and_back_is_the_identity(ux, uy, heading):
    v, omega = dynamics.to_unicycle(np.array([ux, uy]), heading, L)
    np.testing.assert_allclose(dynamics.from_unicycle(v, omega, heading, L), [ux, uy], atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(speeds, st.floats(-10.0, 10.0), angles, st.floats(0.001, 0.2))
def test_the_step_is_the_exact_arc(v, omega, heading, dt):
    # against 4000 small steps of the centre's ODE, away from Q's border
    q = np.array([0.5, 0.5])
    got, h = dynamics.unicycle_step(q, heading, v * 0.1, omega, dt, L)
    c, th, n = q - L * np.array([math.cos(heading), math.sin(heading)]), heading, 4000
    for _ in range(n):  # midpoint rule
        mid = th + omega * dt / n / 2
        c = c + v * 0.1 * dt / n * np.array([math.cos(mid), math.sin(mid)])
        th += omega * dt / n
    np.testing.assert_allclose(got, c + L * np.array([math.cos(th), math.sin(th)]), atol=1e-9)
    assert h == pytest.approx(dynamics.wrap(th), abs=1e-9) and -math.pi <= h <= math.pi


@settings(max_examples=100, deadline=None)
@given(speeds, speeds, angles)
def test_the_look_ahead_point_moves_at_u(ux, uy, heading):
    # the point of the diffeomorphism: q' = u, to first order in dt
    u, q, dt = np.array([ux, uy]) * 0.1, np.array([0.5, 0.5]), 1e-6
    v, omega = dynamics.to_unicycle(u, heading, L)
    after, _ = dynamics.unicycle_step(q, heading, v, omega, dt, L)
    np.testing.assert_allclose((after - q) / dt, u, atol=1e-5)


@settings(max_examples=200, deadline=None)
@given(speeds, speeds, angles, st.floats(0.0, 0.05), st.floats(0.01, 0.3))
def test_a_ticks_drive_is_its_parts(ux, uy, heading, reach, dt):
    # dynamics.drive, a robot's tick, equals the map, the limits and the exact step in turn
    u, q = np.array([ux, uy]), np.array([0.4, 0.6])
    step = math.hypot(ux, uy) * dt
    short = u * (reach / step) if step > reach else u
    v, omega = dynamics.limited(*dynamics.to_unicycle(short, heading, L), 0.25, 2.0)
    want, h = dynamics.unicycle_step(q, heading, v, omega, dt, L)
    got = dynamics.drive(q, heading, u, dt, L, 0.25, 2.0, reach)
    np.testing.assert_allclose(got[0], want, atol=1e-12)
    assert (got[1], got[2], got[3]) == pytest.approx((h, v, omega), abs=1e-12)


@given(st.floats(-5, 5), st.floats(-50, 50))
def test_the_limits_scale_speed_and_turn_rate_together(v, omega):
    lv, lw = dynamics.limited(v, omega, 0.25, 2.0)
    assert abs(lv) <= 0.25 + 1e-12 and abs(lw) <= 2.0 + 1e-12
    if v and omega:
        assert lv / v == pytest.approx(lw / omega)  # one factor: the look-ahead point's direction kept
    if abs(v) <= 0.25 and abs(omega) <= 2.0:
        assert (lv, lw) == (v, omega)


def test_bodies_are_behind_the_positions_and_points_are_their_own():
    P = np.array([[0.5, 0.5], [0.2, 0.3]])
    np.testing.assert_allclose(dynamics.centres(P, np.array([0.0, math.nan]), L), [[0.45, 0.5], [0.2, 0.3]])
    np.testing.assert_allclose(dynamics.centres(P[0], math.pi / 2, L), [0.5, 0.45])


def test_headings_are_seeded():
    a = dynamics.initial_headings(20, 3)
    assert np.array_equal(a, dynamics.initial_headings(20, 3)) and not a.flags.writeable
    assert not np.array_equal(a, dynamics.initial_headings(20, 4))
    assert (np.abs(a) <= math.pi).all() and np.ptp(a) > 3


def test_a_seeded_start_keeps_the_bodies_apart_not_the_positions():
    from swarm_emulator.agent.control import initial_positions

    P = initial_positions(60, 1, "random", 0.04, L)
    bodies = dynamics.centres(P, dynamics.initial_headings(60, 1), L)
    d = np.hypot(*(bodies[:, None] - bodies[None]).transpose(2, 0, 1))
    assert d[np.triu_indices(60, 1)].min() >= 0.08
    assert not np.array_equal(P, initial_positions(60, 1, "random", 0.04))  # points: their own draws


def test_the_barrier_stops_a_unicycle_driving_at_a_neighbour_and_lets_it_turn():
    # a unicycle facing east at a neighbour 0.11 away, D = 0.1: asked to go north-east, its
    # centre may only come closer as fast as the half-constraint allows; the turn is free
    p, other, u0 = np.array([0.4, 0.5]), np.array([[0.51, 0.5]]), np.array([0.3, 0.3])
    u = safety.barrier(u0, p, other, np.zeros(1), 0.1, 5.0, heading=0.0)
    h = 0.11 ** 2 - 0.1 ** 2
    assert u[0] == pytest.approx(5.0 * h / 2 / 0.22)  # -2 d . (e . u) e <= gamma h / 2, tight
    assert u[1] == pytest.approx(0.3)  # the part along e-perp (the turn) is left as asked


def test_a_law_that_commands_v_omega_needs_unicycles():
    with pytest.raises(C.ConfigError, match=r'^control.law: lawbook:Spin commands \(v, omega\).*swarm.dynamics = "unicycle"'):
        C.load(None, ['control.law="lawbook:Spin"'])
    with pytest.raises(C.ConfigError, match="control.max_turn_rate"):
        C.load(None, ['swarm.dynamics="unicycle"', "control.max_turn_rate=0"])
    with pytest.raises(C.ConfigError, match="control.look_ahead"):
        C.load(None, ['swarm.dynamics="unicycle"', "control.look_ahead=-0.1"])


def test_a_law_that_commands_v_omega_drives_its_unicycle(tmp_path):
    # lawbook:Spin turns on the spot at 1 rad/s (v = 0): the centre stays, the position
    # (0.05 ahead of it) goes round it
    cfg = C.load(None, ['control.law="lawbook:Spin"', 'swarm.dynamics="unicycle"', "swarm.n_robots=2",
                        "run.duration_s=2"])
    (tmp_path / "sim").mkdir()
    simulate(cfg, tmp_path / "sim")
    rows = [r for r in csvrows(tmp_path / "sim" / "trajectories.csv") if r["id"] == "0"]
    P = np.array([[float(r["x"]), float(r["y"])] for r in rows])
    centre = P[0] - L * np.array([math.cos(float(rows[0]["heading"])), math.sin(float(rows[0]["heading"]))])
    np.testing.assert_allclose(np.hypot(*(P - centre).T), L, atol=1e-9)
    turned = np.unwrap([float(r["heading"]) for r in rows])
    assert turned[-1] - turned[0] == pytest.approx(float(rows[-1]["t"]) - float(rows[0]["t"]), abs=0.15)


def test_unicycles_cover_as_single_integrators_do(tmp_path):
    # figure 5 (the default scenario) converges with unicycles, to the single integrators' H
    (tmp_path / "points").mkdir(), (tmp_path / "bodies").mkdir()
    ref = simulate(C.load(None, []), tmp_path / "points")
    got = simulate(C.load(None, ['swarm.dynamics="unicycle"']), tmp_path / "bodies")
    assert got["converged"] and ref["converged"]
    assert got["H_final"] == pytest.approx(ref["H_final"], rel=1e-3)
    headings = {r["id"]: float(r["heading"]) for r in csvrows(tmp_path / "bodies" / "trajectories.csv")}
    assert len(headings) == 10 and all(abs(h) <= math.pi for h in headings.values())
    assert "heading" not in csvrows(tmp_path / "points" / "trajectories.csv")[0]


@pytest.mark.integration
def test_unicycles_with_bodies_and_the_barrier_in_robot_processes_match_the_simulation(tmp_path):
    # the 3x3 grid, relayed: headings travel robot -> relay -> robot, the barrier keeps the
    # bodies apart on both backends, and the emulation ends where the simulation does
    from swarm_emulator.experiments.run import runner

    cfg = C.load(None, [*NEAR_GRID3_SCENARIO, 'swarm.dynamics="unicycle"', "swarm.radius=0.03",
                        'safety.filter="barrier"'])
    emu = runner.run(cfg, tmp_path / "emu", relay=True)
    ref = matches_simulation(emu, cfg, tmp_path / "sim")
    assert emu["H_final"] == pytest.approx(1 / 108, rel=0.02) and ref["H_final"] == pytest.approx(1 / 108, rel=0.02)
    assert emu["collisions"] == ref["collisions"] == 0
    assert not [e for e in read_events(tmp_path / "emu" / "events.jsonl") if e["event"] == "law_error"]
