"""Config loading: defaults, overrides, round trips, and one-line errors that name the key."""

import math

import pytest

from swarm_emulator.experiments import config as C
from swarm_emulator.supervisor.settings import Failure


def test_defaults_are_the_figure_5_minimum_variance_scenario():
    cfg = C.load()
    assert (cfg.swarm.n_robots, cfg.control.law, cfg.control.alpha) == (10, "mixing", -1.0)
    assert [g.center for g in cfg.environment.gaussians] == [(0.2, 0.2), (0.8, 0.8)]
    assert all(g.variance == 0.2 for g in cfg.environment.gaussians)


def test_overrides_and_round_trip(tmp_path):
    cfg = C.load(None, ['control.alpha="-inf"', "network.range=0.3", "swarm.n_robots=2",
                        "swarm.initial=[[0.1, 0.2], [0.3, 0.4]]",
                        'failures=[{at_s = 1.5, robots = [1], mode = "freeze"}]'])
    assert cfg.control.alpha == -math.inf and cfg.network.range == 0.3
    assert cfg.swarm.initial == ((0.1, 0.2), (0.3, 0.4))
    assert cfg.failures == (Failure(1.5, (1,), "freeze"),)
    C.save(cfg, tmp_path / "c.toml")
    assert C.load(tmp_path / "c.toml") == cfg


def test_voronoi_law_means_alpha_minus_infinity():
    assert C.load(None, ['control.law="voronoi"']).alpha == -math.inf


# Each case has exactly one error, so the message must name exactly that key: the prefix
# is "key:", and "swarm.initial[0]" cannot pass for "swarm.initial[2]".
@pytest.mark.parametrize("overrides, key", [
    (['control.alpha="x"'], "control.alpha"),
    (["control.alpha=0"], "control.alpha"),
    (["network.loss=-0.1"], "network.loss"),
    (["network.loss=1.5"], "network.loss"),
    (["swarm.n_robots=0"], "swarm.n_robots"),
    (["swarm.n_robots=2.5"], "swarm.n_robots"),
    (["control.bogus=1"], "control.bogus"),
    (["network.latency_ms=true"], "network.latency_ms"),
    (['control.law="herding"'], "control.law"),
    (['swarm.initial="middle"'], "swarm.initial"),
    (["swarm.n_robots=3", "swarm.initial=[[0.1, 0.2]]"], "swarm.initial"),
    (["swarm.n_robots=3", "swarm.initial=[[0.1, 1.2], [0.5, 0.5], [0.3, 0.3]]"], "swarm.initial[0]"),
    (["swarm.n_robots=3", "swarm.initial=[[0.1, 0.2], [0.5, 0.5], [0.5, 0.5]]"], "swarm.initial[2]"),
    (['failures=[{at_s = 1, robots = [99]}]'], "failures[0].robots"),
    (['failures=[{at_s = 1, robots = [0], mode = "explode"}]'], "failures[0].mode"),
    (['environment.density="grid"'], "environment.grid_file"),
    (["bogus.key=1"], "--set bogus.key"),
])
def test_bad_values_name_their_key(overrides, key):
    with pytest.raises(C.ConfigError) as err:
        C.load(None, overrides)
    message = str(err.value)
    assert message.startswith(key + ":") and "\n" not in message


def test_valid_values_are_taken_as_given():
    cfg = C.load(None, ['control.step="lloyd"', 'network.loss_model="gilbert_elliott"',
                        "swarm.n_robots=3", "swarm.initial=[[0.1, 0.2], [0.5, 0.5], [1.0, 0.0]]"])
    assert cfg.control.step == "lloyd" and cfg.network.loss_model == "gilbert_elliott"
    assert cfg.swarm.initial == ((0.1, 0.2), (0.5, 0.5), (1.0, 0.0))  # Q's corners are in Q


@pytest.mark.parametrize("overrides, key", [
    (["swarm.n_robots=2", "swarm.initial=[[0.5, 0.5], [0.5, 0.5]]"], "swarm.initial[1]"),
    (['control.law="voronoi"', "control.prior_w=0.1"], "control.prior_w"),
    (["run.metrics_hz=0.1"], "run.watchdog_s"),
    (["run.duration_s=5", "failures=[{at_s = 5, robots = [0]}]"], "failures[0].at_s"),
    (["environment.gaussians=[{center = [30.0, 30.0], variance = 0.01}]"], "environment.gaussians"),
    (["environment.resolution=2000"], "environment.resolution"),
    (["control.alpha=0.001"], "control.alpha"),
])
def test_values_that_would_break_a_run_later_are_refused_now(overrides, key):
    with pytest.raises(C.ConfigError) as err:
        C.load(None, overrides)
    assert str(err.value).startswith(key + ":")


def test_lloyd_step_is_refused_for_the_potential_law():
    with pytest.raises(C.ConfigError, match="^control.step"):
        C.load(None, ['control.law="potential"', 'control.step="lloyd"'])


def test_file_errors_name_the_file(tmp_path):
    with pytest.raises(C.ConfigError, match="missing.toml: config file not found"):
        C.load(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[swarm\n")
    with pytest.raises(C.ConfigError, match="bad.toml: not valid TOML"):
        C.load(bad)
    unknown = tmp_path / "unknown.toml"
    unknown.write_text("[swarm]\nn_robot = 3\n")
    with pytest.raises(C.ConfigError, match=r"^swarm.n_robot: unknown key"):
        C.load(unknown)


def test_grid_file_is_resolved_next_to_the_config(tmp_path):
    import numpy as np

    np.save(tmp_path / "phi.npy", np.ones((3, 3)))
    (tmp_path / "c.toml").write_text('[environment]\ndensity = "grid"\ngrid_file = "phi.npy"\n')
    cfg = C.load(tmp_path / "c.toml")
    assert cfg.environment.grid_file == str((tmp_path / "phi.npy").resolve())
