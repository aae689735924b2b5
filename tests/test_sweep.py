"""Sweeps: the grid expander as plain equality, sweep files, and whole sweeps on each backend,
including one killed part-way and resumed."""

import os
import signal
import subprocess
import time
from pathlib import Path

import pytest

from swarm_emulator.experiments.studies import sweep as S
from swarm_emulator.experiments.config import scenario_path
from swarm_emulator.supervisor.records import read_summary
from helpers import csvrows, swarm_cli


def write(tmp_path, text, name="s.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_expand_is_the_cartesian_product_with_seeds_innermost():
    sweep = S.Sweep(Path("b.toml"), (0, 1), {}, ({"a": [1, 2], "b": ["x", "y"]},))
    assert [(c.index, c.values, c.seed) for c in S.expand(sweep)] == [
        (0, {"a": 1, "b": "x"}, 0), (0, {"a": 1, "b": "x"}, 1),
        (1, {"a": 1, "b": "y"}, 0), (1, {"a": 1, "b": "y"}, 1),
        (2, {"a": 2, "b": "x"}, 0), (2, {"a": 2, "b": "x"}, 1),
        (3, {"a": 2, "b": "y"}, 0), (3, {"a": 2, "b": "y"}, 1)]


def test_an_array_of_grids_is_the_union_of_their_products_without_repeats():
    sweep = S.Sweep(Path("b.toml"), (7,), {}, ({"t": ["disk"], "r": [0.2, 0.4]},
                                               {"t": ["knn"], "k": [2]}, {"t": ["disk"], "r": [0.4]}))
    assert [c.values for c in S.expand(sweep)] == [
        {"t": "disk", "r": 0.2}, {"t": "disk", "r": 0.4}, {"t": "knn", "k": 2}]
    assert sweep.keys == ["t", "r", "k"]
    assert S.expand(S.Sweep(Path("b.toml"), (0,))) == [S.Cell(0, {}, 0)]  # no grid: the base


def test_a_sweep_file_resolves_its_base_and_sets_every_cell(tmp_path):
    (tmp_path / "scen.toml").write_text("[swarm]\nn_robots = 4\n")
    path = write(tmp_path, 'base = "scen.toml"\nseeds = [3]\n[set]\n"run.duration_s" = 2\n'
                           '[grid]\n"network.loss" = [0.0, 0.5]\n'
                           'failures = [[], [{at_s = 1.0, robots = [1]}]]\n')
    sweep = S.load_sweep(path)
    assert sweep.base == tmp_path / "scen.toml"
    cfgs = [S.scenario(sweep, c) for c in S.expand(sweep)]
    assert [(c.swarm.n_robots, c.swarm.seed, c.run.duration_s, c.network.loss, len(c.failures))
            for c in cfgs] == [(4, 3, 2.0, 0.0, 0), (4, 3, 2.0, 0.0, 1), (4, 3, 2.0, 0.5, 0), (4, 3, 2.0, 0.5, 1)]
    assert S.load_sweep(write(tmp_path, 'base = "fig7_potential"\n', "b.toml")).base == \
        scenario_path("fig7_potential")


@pytest.mark.parametrize("text, message", [
    ('seeds = [0]\n', "base: expected"),
    ('base = "nope"\n', "base: nope: neither a scenario file nor a built-in scenario"),
    ('base = "fig5_voronoi"\nseeds = [1, 1]\n', "seeds: expected a non-empty list of distinct"),
    ('base = "fig5_voronoi"\ngrids = 3\n', "grids: unknown key"),
    ('base = "fig5_voronoi"\n[grid]\n"network.loss" = 0.3\n', "grid.network.loss: expected a non-empty list"),
    ('base = "fig5_voronoi"\n[grid]\n"network.loss" = [0.1, 2.0]\n',
     "cell-0001-seed-0 (network.loss = 2.0): network.loss: must be a probability"),
    ('base = "fig5_voronoi"\n[set]\n"network.bogus" = 1\n', "network.bogus: unknown key"),
])
def test_bad_sweep_files_say_what_is_wrong_in_one_line(tmp_path, text, message):
    with pytest.raises(S.SweepError) as err:
        S.load_sweep(write(tmp_path, text))
    assert message in str(err.value) and str(err.value).startswith(str(tmp_path / "s.toml"))
    assert "\n" not in str(err.value)


def test_every_built_in_study_is_a_valid_sweep():
    assert S.builtin_studies() == ["adaptive", "estimator", "failures", "remark3", "safety", "topology"]
    for name in S.builtin_studies():
        sweep = S.load_sweep(S.sweep_path(name))
        assert len(S.expand(sweep)) >= 12


rows = csvrows


SMALL = ('base = "fig5_min_variance"\nseeds = [0, 1]\n[set]\n"run.duration_s" = 3\n"swarm.n_robots" = 4\n'
         '[grid]\n"network.loss" = [0.0, 0.5]\n"network.range" = [0.3, 1.5]\n'
         'failures = [[], [{at_s = 1.0, robots = [2]}]]\n')


@pytest.fixture(scope="module")
def whole(tmp_path_factory):
    """The SMALL sweep run once, uninterrupted: the run the tests below compare theirs to."""
    tmp = tmp_path_factory.mktemp("whole")
    r = subprocess.run(swarm_cli("sweep", str(write(tmp, SMALL)), "--out", str(tmp / "a"), "--jobs", "2"),
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return tmp / "a"


def test_a_sim_sweep_end_to_end_is_deterministic(tmp_path, whole):
    path = write(tmp_path, SMALL)
    r = subprocess.run(swarm_cli("sweep", str(path), "--out", str(tmp_path / "b"), "--jobs", "2"),
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert (whole / "results.csv").read_bytes() == (tmp_path / "b" / "results.csv").read_bytes()
    table = rows(whole / "results.csv")
    assert len(table) == 16 and [(int(r["cell"]), int(r["seed"])) for r in table] == \
        [(c, s) for c in range(8) for s in (0, 1)]
    assert list(table[0])[:3] == ["network.loss", "network.range", "failures"]
    for column in ("seed", "backend", "run_dir", "converged", "t_converged", "H_initial", "H_final",
                   "H_ref", "n_alive", "sent", "delivered", "dropped_loss", "dropped_range",
                   "delay_mean_ms", "late_ticks", "detection_latency_mean_s", "recovery_s"):
        assert column in table[0]
    for r in table:
        assert (whole / r["run_dir"] / "summary.json").exists()
        crashed = r["failures"] != "none"
        assert int(r["n_alive"]) == (3 if crashed else 4)
        assert (r["detection_latency_mean_s"] == "0.0") == crashed
        ideal = r["network.loss"] == "0.0" and r["network.range"] == "1.5"
        if ideal:  # the run is its own full-knowledge reference
            assert float(r["H_final"]) == float(r["H_ref"])
        assert (int(r["dropped_loss"]) > 0) == (r["network.loss"] == "0.5")
    assert r["failures"] == "1 crash @1"
    assert sorted(p.name for p in (whole / "figures").iterdir()) == [
        "failures.png", "network.loss.png", "network.range.png"]


def test_a_sweep_killed_part_way_resumes_and_loses_nothing(tmp_path, whole):
    path = write(tmp_path, SMALL)
    out = tmp_path / "killed"
    proc = subprocess.Popen(swarm_cli("sweep", str(path), "--out", str(out), "--jobs", "1"),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    results = out / "results.csv"
    deadline = time.monotonic() + 120
    while not (results.exists() and len(results.read_text().splitlines()) >= 4):  # 3 rows done
        assert proc.poll() is None and time.monotonic() < deadline, "the sweep ended before its kill"
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)  # the sweep and its worker, mid-run
    proc.wait()
    kept = rows(results)
    assert 3 <= len(kept) < 16
    r = subprocess.run(swarm_cli("sweep", str(path), "--out", str(out), "--resume"),
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    final = rows(results)
    assert len(final) == 16
    by_key = {(f["cell"], f["seed"]): f for f in final}
    assert all(by_key[(k["cell"], k["seed"])] == k for k in kept)  # finished rows kept as they were
    # and the resumed sweep measured what an uninterrupted one does (the sim is deterministic)
    assert final == rows(whole / "results.csv")
    r = subprocess.run(swarm_cli("sweep", str(path), "--out", str(out)), capture_output=True, text=True)
    assert r.returncode == 2 and "use --resume" in r.stderr


@pytest.mark.integration
def test_an_emulator_sweep_end_to_end(tmp_path):
    path = write(tmp_path, 'base = "fig5_min_variance"\nseeds = [0]\n[set]\n"run.duration_s" = 3\n'
                           '"swarm.n_robots" = 3\n[grid]\n"network.loss" = [0.0, 0.5]\n')
    r = subprocess.run(swarm_cli("sweep", str(path), "--backend", "emulator", "--out", str(tmp_path / "e")),
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    table = rows(tmp_path / "e" / "results.csv")
    assert [(r["network.loss"], r["backend"], r["n_alive"]) for r in table] == [
        ("0.0", "emulator", "3"), ("0.5", "emulator", "3")]
    assert int(table[0]["dropped_loss"]) == 0 < int(table[1]["dropped_loss"])
    assert all(float(r["H_final"]) < float(r["H_initial"]) and r["H_ref"] for r in table)
    # each emulated row says whether the run delivered what it was configured to, and why not;
    # the last line counts the degraded ones (a busy machine may make these 3-robot runs so)
    assert all(r["fidelity"] in ("ok", "degraded") for r in table)
    assert all((r["fidelity"] == "degraded") == bool(r["fidelity_reasons"]) for r in table)
    degraded = sum(r["fidelity"] == "degraded" for r in table)
    assert (f"; {degraded} emulated runs degraded" in r.stdout) == (degraded > 0)


def test_a_failed_emulated_run_names_its_cell(tmp_path, monkeypatch):
    from swarm_emulator.experiments.run import runner

    def fail(cfg, run_dir, **kw):
        raise runner.RunError("robot 2 (pid 1234) exited unexpectedly with status -9")

    monkeypatch.setattr(runner, "run", fail)
    sweep = S.load_sweep(write(tmp_path, 'base = "fig5_voronoi"\n[grid]\n"network.loss" = [0.0, 0.2]\n'))
    with pytest.raises(S.CellFailed, match=r"^cell-0001-seed-0 \(network.loss = 0.2\): robot 2 \(pid"):
        S.run_cell(sweep, S.expand(sweep)[1], tmp_path / "out", "emulator")


def test_reproduce_draws_a_figure_from_its_runs(tmp_path):
    r = subprocess.run(swarm_cli("reproduce", "fig7", "--out", str(tmp_path / "paper")),
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    out = tmp_path / "paper"
    assert (out / "fig7.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    costs = rows(out / "costs.csv")
    assert [(c["figure"], c["scenario"], c["backend"], c["converged"]) for c in costs] == [
        ("fig7", "fig7_potential", "sim", "True")]
    # the table holds the run's own numbers, each in its own column (a float's repr, exactly)
    summary = read_summary(out / "fig7" / "fig7_potential")
    assert (float(costs[0]["H_initial"]), float(costs[0]["H_final"])) == (
        summary["H_initial"], summary["H_final"])
    r = subprocess.run(swarm_cli("reproduce", "fig8"), capture_output=True, text=True)
    assert r.returncode == 2 and "invalid choice: 'fig8'" in r.stderr
