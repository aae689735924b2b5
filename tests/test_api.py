"""The Python API (experiments/api.py) as a notebook or a script calls it: scenarios of every
kind, the Run's tables against the records' own readers, temporary run directories, sweeps,
one small emulated run."""

import gc
import json
import subprocess
import sys
import tempfile

import numpy as np
import pandas as pd
import pytest
from matplotlib.figure import Figure

from swarm_emulator.experiments import api, config
from swarm_emulator.experiments.studies import sweep as sweep_mod
from swarm_emulator.supervisor.records import read_events, read_metrics, read_trajectories
from helpers import csvrows

# a few seconds of simulated time on a coarse grid: about a second of wall time a run
SMALL = {"swarm.n_robots": 4, "environment.resolution": 40, "run.duration_s": 4.0}
FAILING = {**SMALL, "failures": [{"at_s": 1.0, "robots": [2], "mode": "crash"}]}


@pytest.fixture
def temp_dirs(tmp_path, monkeypatch):
    """Where the API's temporary directories go during the test (a folder of its own)."""
    where = tmp_path / "tmp"
    where.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(where))
    return where


def test_a_simulated_run_has_its_files_as_tables(temp_dirs):
    with api.simulate("fig5_voronoi", FAILING) as run:
        d = run.run_dir
        assert d.parent == temp_dirs and run.temporary
        assert run.summary == json.loads((d / "summary.json").read_text())
        assert run.summary["kind"] == "sim" and run.summary["alive"] == [0, 1, 3]
        assert run.config == config.load(d / "config.toml")
        assert run.config.swarm.n_robots == 4 and run.config.control.law == "voronoi"

        m = run.metrics
        assert isinstance(m, pd.DataFrame) and m is run.metrics  # loaded once
        assert list(m.columns) == list(csvrows(d / "metrics.csv")[0])
        expected = read_metrics(d / "metrics.csv")
        for column in ("t", "H_alpha", "n_alive", "delay_mean_ms"):
            assert np.array_equal(m[column].to_numpy(), expected[column], equal_nan=True)
        assert m["n_alive"].dtype.kind == "i" and m["H_alpha"].dtype.kind == "f"

        traj = run.trajectories
        assert list(traj.columns) == ["t", "id", "x", "y", "neighbors"]
        for i, v in read_trajectories(d / "trajectories.csv").items():
            mine = traj[traj["id"] == i]
            assert np.array_equal(mine[["t", "x", "y"]].to_numpy(), v)
        rows = csvrows(d / "trajectories.csv")
        assert list(traj["neighbors"]) == [tuple(int(j) for j in r["neighbors"].split()) for r in rows]
        assert traj["neighbors"].iloc[0] == (1, 2, 3)  # sim: everyone

        events = run.events
        assert list(events.columns[:2]) == ["event", "t"]
        raw = read_events(d / "events.jsonl")
        assert list(events["event"]) == [e["event"] for e in raw]
        crash = events[events["event"] == "failure_injected"].iloc[0]
        assert (crash["t"], crash["robot"], crash["mode"]) == (1.0, 2, "crash")
        assert {"by", "latency_s", "converged"} <= set(events.columns)  # the union of fields

        figs = run.plot()
        assert list(figs) == ["trajectories", "cost"]
        assert all(isinstance(f, Figure) and f.axes for f in figs.values())
        assert figs["cost"].axes[0].get_ylabel() == "H_alpha"
        text = repr(run)
        assert text.startswith(f"Run(sim, {d} (temporary): ") and "3/4 alive" in text
        assert f"H {run.summary['H_initial']:.6g} -> {run.summary['H_final']:.6g}" in text
    assert not d.exists()
    assert list(temp_dirs.iterdir()) == []
    assert len(m) > 10 and run.metrics is m  # what was loaded outlives the directory


def test_a_scenario_is_a_name_a_path_a_dict_or_a_config(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text('[swarm]\nn_robots = 4\n[control]\nlaw = "voronoi"\nalpha = "-inf"\n'
                    '[environment]\nresolution = 40\n[run]\nduration_s = 4.0\n')
    by_name = api.load_scenario("fig5_voronoi", SMALL)
    for scenario in (path, str(path), {"swarm": {"n_robots": 4}, "control": {"law": "voronoi", "alpha": "-inf"},
                                       "environment": {"resolution": 40}, "run": {"duration_s": 4.0}}):
        cfg = api.load_scenario(scenario)
        assert (cfg.swarm.n_robots, cfg.control.law, cfg.environment.resolution, cfg.run.duration_s) == \
            (4, "voronoi", 40, 4.0)
    assert api.load_scenario(by_name) is by_name
    assert api.load_scenario(by_name, {"network.loss": 0.3}).network.loss == 0.3
    assert api.load_scenario(None) == config.load(None)
    user = api.load_scenario({"control": {"law": "lawbook:Centroid"}}, {"control.params.gain": 3.0})
    assert user.control.params == {"gain": 3.0}

    runs = [api.simulate(path, out=tmp_path / "a"),
            api.simulate({"swarm": {"n_robots": 4}, "control": {"law": "voronoi", "alpha": "-inf"}},
                         {"environment.resolution": 40, "run.duration_s": 4.0}, out=tmp_path / "b")]
    # the same scenario, by a file or by a dict with overrides: the same run
    assert runs[0].summary["H_final"] == runs[1].summary["H_final"]
    for run in runs:
        run.close()  # never deletes a directory given as out
        assert (run.run_dir / "summary.json").exists() and not run.temporary
    again = api.Run(tmp_path / "a")
    assert again.summary == runs[0].summary and again.metrics.equals(runs[0].metrics)


def test_out_must_be_new_or_empty_and_a_temporary_run_can_be_kept(tmp_path, temp_dirs):
    (tmp_path / "used").mkdir()
    (tmp_path / "used" / "x").write_text("")
    with pytest.raises(FileExistsError, match=f"^{tmp_path / 'used'}: exists and is not an empty directory$"):
        api.simulate("fig5_voronoi", SMALL, out=tmp_path / "used")
    (tmp_path / "empty").mkdir()
    assert api.simulate("fig5_voronoi", SMALL, out=tmp_path / "empty").run_dir == tmp_path / "empty"

    run = api.simulate("fig5_voronoi", SMALL)
    with pytest.raises(FileExistsError):
        run.keep(tmp_path / "used")
    kept = run.keep(tmp_path / "kept" / "run")
    assert kept == run.run_dir and (kept / "metrics.csv").exists() and not run.temporary
    with pytest.raises(ValueError, match="not a temporary run directory"):
        run.keep(tmp_path / "again")
    del run
    gc.collect()
    assert (kept / "summary.json").exists()

    run = api.simulate("fig5_voronoi", SMALL)
    run.close()
    assert not run.run_dir.exists() and not run.temporary
    for lazy in ("metrics", "plot"):  # not loaded before: too late now
        with pytest.raises(FileNotFoundError, match="the run directory was removed"):
            getattr(run, lazy)() if lazy == "plot" else getattr(run, lazy)

    run = api.simulate("fig5_voronoi", SMALL)  # without close: when it is collected
    d = run.run_dir
    del run
    gc.collect()
    assert not d.exists() and list(temp_dirs.iterdir()) == []
    with pytest.raises(FileNotFoundError, match="not a finished run directory"):
        api.Run(tmp_path)


@pytest.mark.parametrize("overrides, message", [
    ({"network.los": 0.3}, r"^network\.los: unknown key \(known: "),
    ({"netwrk.loss": 0.3}, r"^netwrk\.loss: expected section\.key with section one of "),
    ({"network.loss": 1.5}, r"^network\.loss: must be a probability"),
    ({"swarm.n_robots": "4"}, r"^swarm\.n_robots: expected an integer, got '4'$"),
])
def test_a_bad_override_is_a_one_line_config_error_naming_the_key(tmp_path, temp_dirs, overrides, message):
    with pytest.raises(api.ConfigError, match=message) as err:
        api.simulate("fig5_voronoi", overrides)
    assert "\n" not in str(err.value)
    assert list(temp_dirs.iterdir()) == []  # refused before anything ran
    with pytest.raises(api.ConfigError, match="nope: neither a scenario file nor a built-in scenario"):
        api.load_scenario("nope")
    with pytest.raises(TypeError, match="overrides: expected a dict"):
        api.load_scenario("fig5_voronoi", ["network.loss=0.3"])


def test_an_emulation_refuses_options_that_do_not_go_together_before_anything_starts(temp_dirs):
    for kw, message in (({"routers": 0}, "^routers = 0"), ({"secure": True, "connect": "tcp/127.0.0.1:1"}, "^secure:"),
                        ({"cluster": "tcp://127.0.0.1:1", "connect": "tcp/127.0.0.1:1"}, "^cluster:"),
                        ({"cluster": "tcp://127.0.0.1:1", "routers": 2}, "^cluster:"),
                        ({"cluster": "nowhere"}, "^cluster 'nowhere': expected a scheduler address such as tcp://")):
        with pytest.raises(ValueError, match=message):
            api.emulate("fig5_min_variance", **kw)
    assert list(temp_dirs.iterdir()) == []  # and no run directory was made


def test_importing_the_api_starts_and_loads_nothing_heavy():
    code = ("import sys, threading; import swarm_emulator.experiments.api as api; "
            "print(sorted(m for m in ('zenoh', 'pandas', 'rerun', 'matplotlib') if m in sys.modules), "
            "threading.active_count())")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.split() == ["[]", "1"]


def test_a_sweep_of_a_dict_is_its_results_table_typed(tmp_path, temp_dirs):
    spec = {"base": "fig5_min_variance", "seeds": [3], "set": SMALL, "grid": {"network.loss": [0.0, 0.5]}}
    table = api.sweep(spec, jobs=1, out=tmp_path / "sw")
    rows = sweep_mod.read_results(tmp_path / "sw" / "results.csv")
    assert list(table.columns) == list(rows[0]) and len(table) == len(rows) == 2
    assert list(table.columns[:5]) == ["network.loss", "cell", "seed", "backend", "run_dir"]
    assert table["converged"].dtype == bool and table["n_alive"].dtype.kind == "i"
    assert table["H_final"].dtype.kind == "f" and table["network.loss"].tolist() == [0.0, 0.5]
    for (_, mine), theirs in zip(table.iterrows(), rows):
        for column, text in theirs.items():
            value = mine[column]
            if column == "run_dir":
                assert value == str((tmp_path / "sw" / text).resolve())
            elif text == "":
                assert pd.isna(value), column
            elif isinstance(value, str):  # backend, a verdict: words stay words
                assert value == text and not text.replace(".", "").isdigit(), column
            elif isinstance(value, (bool, np.bool_)):
                assert value == (text == "True") and text in ("True", "False"), column
            else:
                assert float(value) == float(text), column
    run = api.Run(table["run_dir"][1])
    assert run.config.network.loss == 0.5 and run.summary["H_final"] == table["H_final"][1]

    alone = api.sweep({"base": "fig5_min_variance", "set": SMALL}, jobs=1)  # no out: only the table
    assert len(alone) == 1 and alone["run_dir"].isna().all() and list(temp_dirs.iterdir()) == []
    assert alone["H_final"][0] != table["H_final"][0]  # seed 0, not 3

    with pytest.raises(sweep_mod.SweepError, match=r"^sweep: seeds: expected a non-empty list"):
        api.sweep({"base": "fig5_min_variance", "seeds": []})
    with pytest.raises(sweep_mod.SweepError, match=r"^sweep: cell-0001-seed-0 \(network\.loss = 2\.0\): "
                                                   r"network\.loss: must be a probability"):
        api.sweep({"base": "fig5_min_variance", "grid": {"network.loss": [0.1, 2.0]}})
    with pytest.raises(FileExistsError):
        api.sweep(spec, jobs=1, out=tmp_path / "sw")  # resume=True would continue it


@pytest.mark.integration
def test_a_small_emulated_run_is_a_run_like_any_other(tmp_path, temp_dirs, no_process_left_behind):
    run = api.emulate("fig5_min_variance", {**SMALL, "swarm.n_robots": 3, "run.duration_s": 3.0})
    assert run.summary["kind"] == "emulator" and run.summary["n_robots"] == 3
    assert run.metrics["n_alive"].max() == 3 and set(run.trajectories["id"]) == {0, 1, 2}
    assert run.events["event"].iloc[0] == "run_start" and (run.run_dir / "pids.json").exists()
    assert repr(run).startswith("Run(emulator, ")
    run.close()
    assert list(temp_dirs.iterdir()) == []
