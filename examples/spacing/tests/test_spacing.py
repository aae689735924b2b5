"""The spacing package's own tests, as a user writes them. Installing swarm-emulator registers
its pytest plugin, so ``swarm`` and ``zenoh_router`` are fixtures here without a conftest.py."""

import itertools
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from swarm_emulator.agent.conformance import check_law
from swarm_emulator.experiments import api
from swarm_emulator.netmodel import session

HERE = Path(__file__).parents[1]
SCENARIO = HERE / "scenario.toml"
SMALL = {"swarm.n_robots": 5, "environment.resolution": 40}


def closest_pair(positions):
    P = np.array(list(positions.values()))
    return min(np.hypot(*(a - b)) for a, b in itertools.combinations(P, 2))


def test_the_law_passes_the_conformance_check():
    failed = [v for v in check_law(api.load_scenario(SCENARIO)) if not v.passed]
    assert not failed, failed


def test_bad_params_are_refused_naming_the_key():
    with pytest.raises(ValueError, match=r"^control.params.min_distance: must be a number > 0"):
        api.load_scenario(SCENARIO, {"control.params.min_distance": -1})
    with pytest.raises(ValueError, match=r"^control.params.spacing: unknown"):
        api.load_scenario(SCENARIO, {"control.params.spacing": 1})
    with pytest.raises(ValueError, match=r"^environment.params.width: must be a number > 0"):
        api.load_scenario(SCENARIO, {"environment.params.width": 0})


def test_robots_keep_their_distance_and_cover_the_hot_spots():
    with api.simulate(SCENARIO) as run:
        assert run.summary["converged"] and sum(run.summary["law_errors"].values()) == 0
        assert closest_pair(run.summary["final_positions"]) > 0.9 * run.config.control.params["min_distance"]
        H = run.metrics["H_alpha"]
        assert H.iloc[-1] < 0.7 * H.iloc[0]


def test_the_emulated_swarm_agrees_with_the_simulator_on_an_ideal_link():
    # four times the scenario's gain: converged in 3.9 simulated s rather than 13.1
    ideal = {**SMALL, "run.duration_s": 30, "run.tolerance": 1e-3, "control.params.gain": 8.0}
    with api.simulate(SCENARIO, ideal) as sim, api.emulate(SCENARIO, ideal) as emu:
        assert sim.summary["converged"] and emu.summary["converged"]
        a = np.array(list(sim.summary["final_positions"].values()))
        b = np.array(list(emu.summary["final_positions"].values()))
        assert np.abs(a - b).max() < 0.02


def test_a_crash_under_loss_leaves_the_others_spread_out(swarm):
    run = swarm(SCENARIO, {**SMALL, "run.duration_s": 4, "network.loss": 0.3})
    run.wait_started(timeout=60)
    run.inject(2, "crash")
    assert run.wait_lost(2, timeout=20)["by"] == "liveliness"
    summary = run.result(timeout=90).summary
    assert summary["alive"] == [0, 1, 3, 4] and summary["dropped_loss"] > 0
    assert closest_pair(summary["final_positions"]) > 0.5 * run.config.control.params["min_distance"]


def test_our_own_client_on_the_runs_router_hears_its_poses(zenoh_router, swarm):
    run = swarm(SCENARIO, {**SMALL, "run.duration_s": 3}, connect=zenoh_router)
    with zenoh.open(session.config("client", connect=[zenoh_router])) as z:
        poses = z.declare_subscriber(session.Keys(run.run_id).pose_all, zenoh.handlers.FifoChannel(256))
        run.wait_started(timeout=60)
        heard, deadline = set(), time.monotonic() + 30
        while heard != set(range(5)) and time.monotonic() < deadline:
            sample = poses.try_recv()
            if sample is None:
                time.sleep(0.01)
            else:
                heard.add(session.key_id(sample.key_expr))
        poses.undeclare()
    assert heard == set(range(5))
    assert run.result(timeout=60).summary["failed"] is None


def test_a_sweep_over_loss_on_both_backends():
    spec = {"base": str(SCENARIO), "seeds": [0], "set": {**SMALL, "run.duration_s": 2},
            "grid": {"network.loss": [0.0, 0.5]}}
    sim = api.sweep(spec)
    emu = api.sweep(spec, backend="emulator", jobs=2)
    for table in (sim, emu):
        assert list(table["network.loss"]) == [0.0, 0.5] and (table["law_errors"] == 0).all()
        assert table["dropped_loss"].iloc[0] == 0 < table["dropped_loss"].iloc[1]
    assert list(emu["backend"]) == ["emulator"] * 2
