"""The safety filter (``[safety] filter = "barrier"``, ``agent.safety``): the nearest velocity
that keeps every heard neighbour clear, and, with ``age_aware``, clear of where it may be now."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarm_emulator.agent.safety import barrier, nearest
from swarm_emulator.experiments import api, config
from swarm_emulator.experiments.config import ConfigError


def dykstra(u0, A, b, rounds=4000):
    """The projection of u0 on {A u <= b} by Dykstra's alternating projections: another way
    to the same answer."""
    x, corrections = np.array(u0, float), np.zeros((len(b), 2))
    for _ in range(rounds):
        for k in range(len(b)):
            y = x + corrections[k]
            over = A[k] @ y - b[k]
            x_new = y - max(over, 0.0) / (A[k] @ A[k]) * A[k]
            corrections[k] = y - x_new
            x = x_new
    return x


halfplanes = st.integers(1, 5).flatmap(lambda m: st.tuples(
    st.lists(st.tuples(st.floats(-1, 1), st.floats(-1, 1)).filter(lambda a: abs(a[0]) + abs(a[1]) > 0.1),
             min_size=m, max_size=m),
    st.lists(st.floats(0, 1), min_size=m, max_size=m)))


@settings(deadline=None, max_examples=30)
@given(st.tuples(st.floats(-2, 2), st.floats(-2, 2)), halfplanes)
def test_the_active_set_answer_is_the_projection(u0, planes):
    A, b = np.array(planes[0], float), np.array(planes[1], float)  # b >= 0: 0 is feasible
    u = nearest(np.array(u0), A, b)
    assert u is not None and (A @ u <= b + 1e-9).all()
    assert np.allclose(u, dykstra(u0, A, b), atol=1e-5)


def test_a_robot_heading_into_a_neighbour_is_turned_aside_and_one_clear_of_it_is_left_alone():
    p, other = np.array([0.5, 0.5]), np.array([[0.56, 0.5]])
    u = barrier(np.array([1.0, 0.2]), p, other, np.zeros(1), distance=0.04, gamma=5.0)
    h = 0.06 ** 2 - 0.04 ** 2
    assert -2 * (p - other[0]) @ u == pytest.approx(5.0 * h / 2)  # its half, exactly at the bound
    assert u[1] == pytest.approx(0.2)  # nothing changed that did not have to
    away = np.array([-1.0, 0.0])
    assert barrier(away, p, other, np.zeros(1), 0.04, 5.0) is away


def test_a_robot_against_a_wall_is_not_slid_into_its_neighbour():
    # on the wall y = 0, asked east past a neighbour up and to the east: the constraint alone
    # turns it down into the wall, which the integration's clip to Q takes away, leaving a step
    # east that breaks it; with the box of steps that stay in Q the answer keeps both
    from swarm_emulator.agent.dynamics import integrate
    from swarm_emulator.agent.safety import box

    p, other, u0, dt = np.array([0.5, 0.0]), np.array([[0.53, 0.03]]), np.array([0.25, 0.0]), 0.1
    h, b = 0.03 ** 2 * 2 - 0.04 ** 2, 5.0 * (0.03 ** 2 * 2 - 0.04 ** 2) / 2
    alone = barrier(u0, p, other, np.zeros(1), 0.04, 5.0)
    slid = (integrate(p, alone, dt, 1.0) - p) / dt
    assert alone[1] < 0 and -2 * (p - other[0]) @ slid > b  # the clip broke the constraint
    u = barrier(u0, p, other, np.zeros(1), 0.04, 5.0, box=box(p, dt))
    step = (integrate(p, u, dt, 1.0) - p) / dt
    assert np.allclose(step, u) and -2 * (p - other[0]) @ u <= b + 1e-12 and h > 0
    assert u[0] == pytest.approx(b / 0.06) and u[1] == pytest.approx(0.0, abs=1e-12)


def test_with_an_overlapping_pair_no_constraint_that_can_bind_is_left_out():
    # one neighbour overlaps (h < 0): meeting its constraint drives the robot away fast, towards
    # a second neighbour that the pre-test (4 |u0| d <= gamma h / 2) would leave out, as if the
    # answer were within |u0| of u0: it is not, and that clear pair's constraint must still hold
    p, others = np.array([0.0, 0.0]), np.array([[-0.05, 0.0], [0.15, 0.0]])
    u = barrier(np.array([0.01, 0.0]), p, others, np.zeros(2), 0.1, 5.0)
    h = ((p - others) ** 2).sum(axis=1) - 0.1 ** 2
    assert h[0] < 0 < h[1]
    assert -2 * (p - others[1]) @ u <= 5.0 * h[1] / 2 + 1e-12  # the clear pair's half holds
    assert -2 * (p - others[0]) @ u <= 1e-12  # the overlapping pair comes no closer


def consensus(*overrides):
    """The paper's consensus regime (alpha = 1): without a filter every pair of bodies meets."""
    return config.load(None, ["swarm.n_robots=10", "control.alpha=1.0", "run.duration_s=8",
                              "swarm.radius=0.02", "environment.resolution=40", "run.tolerance=1e-12",
                              *overrides])


@pytest.fixture(scope="module")
def runs():
    nets = {"ideal": [], "late": ["network.latency_ms=150", "network.loss=0.3"]}
    filters = {"none": [], "barrier": ['safety.filter="barrier"'],
               "age-aware": ['safety.filter="barrier"', "safety.age_aware=true"]}
    return {(n, f): api.simulate(consensus(*nets[n], *filters[f])).summary for n in nets for f in filters}


def test_without_a_filter_every_pair_collides(runs):
    for net in ("ideal", "late"):
        s = runs[net, "none"]
        assert s["collisions"] == 45 and s["min_distance"] == 0.0 and s["safety"]["interventions"] == 0


def test_the_plain_barrier_trusts_late_poses_and_collides_and_the_age_aware_one_does_not(runs):
    # on an ideal link (every pose a tick old) the plain barrier holds the pairs at D; under
    # latency and loss it steers by poses up to a staleness old and pairs collide; widened by
    # how far each neighbour may have moved, the barrier keeps them all clear
    assert runs["ideal", "barrier"]["collisions"] == 0 and runs["ideal", "barrier"]["min_distance"] >= 0.04 - 1e-12
    assert runs["late", "barrier"]["collisions"] > 0 and runs["late", "barrier"]["min_distance"] < 0.039
    for net in ("ideal", "late"):
        s = runs[net, "age-aware"]
        assert s["collisions"] == 0 and s["min_distance"] >= 0.04 and s["safety"]["interventions"] > 0


def test_what_the_filter_costs_the_swarm_is_its_cost(runs):
    H = {f: runs["late", f]["H_final"] for f in ("none", "barrier", "age-aware")}
    assert H["none"] < H["barrier"] < H["age-aware"]  # room kept is coverage lost, here consensus


def test_a_barrier_with_nothing_to_keep_is_one_line():
    with pytest.raises(ConfigError, match=r'^safety.filter: "barrier" keeps the robots a distance apart'):
        config.load(None, ['safety.filter="barrier"'])
    with pytest.raises(ConfigError, match=r"^safety.gamma: must be > 0"):
        config.load(None, ["safety.gamma=0", "swarm.radius=0.01"])


@pytest.mark.integration
def test_robot_processes_keep_clear_with_the_age_aware_barrier(swarm):
    s = swarm(consensus('safety.filter="barrier"', "safety.age_aware=true", "swarm.n_robots=6",
                        "run.duration_s=6", "network.latency_ms=100")).result(timeout=120).summary
    assert s["collisions"] == 0 and s["min_distance"] >= 0.04 and s["safety"]["interventions"] > 0
