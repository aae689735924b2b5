"""Sweeps on a Dask cluster (experiments/cluster/sweep.py): a real two-worker LocalCluster, each worker
its own process standing in for a host, started once for the module. The simulator is
deterministic, so a cluster sweep must give a local sweep's results.csv byte for byte."""

import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
from pathlib import Path

import psutil
import pytest

distributed = pytest.importorskip("distributed")  # a guard only: CI installs the cluster extra

from swarm_emulator.experiments import api, cli  # noqa: E402
from swarm_emulator.experiments.cluster import connection  # noqa: E402
from swarm_emulator.experiments.cluster.connection import ClusterError  # noqa: E402
from swarm_emulator.experiments.cluster.sweep import TOPIC, Cluster, refs_dir  # noqa: E402
from swarm_emulator.experiments.studies import sweep as S  # noqa: E402
from helpers import NEVER_CONVERGES, csvrows, spawn, swarm_cli, wait_for  # noqa: E402

SPEC = {"base": "fig5_min_variance", "seeds": [0, 1],
        "set": {"run.duration_s": 3, "swarm.n_robots": 4},
        "grid": {"network.loss": [0.0, 0.5], "failures": [[], [{"at_s": 1.0, "robots": [2]}]]}}
# results.csv of a simulated sweep has no wall-clock column (t_converged, the delays and the
# message counts are all on the simulated clock); in a run directory only rerun's recording
# carries wall-clock time (and ids of its own), so it is the one file not compared
WALL_CLOCK_FILES = {"recording.rrd"}


@pytest.fixture(scope="module")
def dask_client():
    # dashboard_address=None would still start the scheduler's HTTP server, on 8787 first,
    # which may be another's on a shared machine: a free loopback port instead
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, scheduler_port=0,
                                  dashboard_address="127.0.0.1:0", host="127.0.0.1",
                                  resources={connection.ROBOTS: connection.worker_robots(cores=1)}) as lc, \
            distributed.Client(lc) as client:
        yield client


@pytest.fixture
def two_workers(dask_client):
    """The module's client with both workers up (a test may have killed one)."""
    dask_client.wait_for_workers(2, timeout=60)
    return dask_client


def started(client, since: int = 0) -> list[dict]:
    """The tasks' "started" events since the ``since``-th: which cell started on which worker."""
    return [msg for _, msg in client.get_events(TOPIC)[since:]]


def cache(dask_worker) -> Path:
    """A worker's cache of reference runs."""
    return refs_dir(dask_worker)


def cell_of(event: dict) -> str:
    """The cell a "started" event is of: its task key is swarm-<submission>-<cell name>."""
    return event["key"].split("-", 2)[2]


def files(run_dir):
    return {p.relative_to(run_dir): p.read_bytes() for p in sorted(run_dir.rglob("*"))
            if p.is_file() and p.name not in WALL_CLOCK_FILES}


def test_a_sim_sweep_on_the_cluster_gives_the_local_sweeps_rows_and_run_directories(tmp_path, two_workers):
    plan = S.from_dict(SPEC)
    since = len(started(two_workers))
    seen = []
    two_workers.run(lambda dask_worker: shutil.rmtree(cache(dask_worker), ignore_errors=True))
    S.run_sweep(plan, tmp_path / "cluster", executor=Cluster(two_workers, status=lambda r, f: seen.append((r, f))))
    S.run_sweep(plan, tmp_path / "local", executor=S.Local(2))
    local, remote = tmp_path / "local", tmp_path / "cluster"
    assert (remote / "results.csv").read_bytes() == (local / "results.csv").read_bytes()
    assert len(csvrows(remote / "results.csv")) == 8
    for cell in S.expand(plan):
        shipped = files(remote / "runs" / cell.name)
        assert shipped and shipped == files(local / "runs" / cell.name), cell.name
    # each cell ran once, on both workers between them; the bar's counts went up and came back
    events = started(two_workers, since)
    assert sorted(cell_of(e) for e in events) == sorted(c.name for c in S.expand(plan))
    assert len({e["worker"] for e in events}) == 2
    assert max(r for r, _ in seen) >= 1 and seen[-1] == (0, 0)
    assert not (remote / "refs").exists()  # the references are the workers' cache
    # and each H_ref reference ran on one worker only (a run directory; the other worker got
    # its summary.json); H_opt_n's references, of the survivors, each cell runs where it is
    ran = two_workers.run(lambda dask_worker: [p.parent.name for p in cache(dask_worker).glob("*/trajectories.csv")])
    ran = [name for names in ran.values() for name in names]
    shared = {S.reference_name(S.reference_config(cfg)) for cfg in map(lambda c: S.scenario(plan, c), S.expand(plan))
              if S.needs_reference(cfg, "sim")}
    assert len(shared) == 4 and all(ran.count(name) == 1 for name in shared)


def test_a_worker_killed_mid_cell_loses_no_row_and_doubles_none(tmp_path, two_workers):
    spec = {"base": "fig5_min_variance", "seeds": [0, 1],
            "set": {"run.duration_s": 60, "swarm.n_robots": 4, "run.tolerance": 1e-12},
            "grid": {"network.loss": [0.0, 0.3]}}
    plan, out = S.from_dict(spec), tmp_path / "killed"
    pids = two_workers.run(os.getpid)
    since = len(started(two_workers))
    result: dict = {}
    sweeping = threading.Thread(target=lambda: result.update(rows=S.run_sweep(plan, out, executor=Cluster(two_workers))))
    sweeping.start()
    wait_for(lambda: started(two_workers, since), 60, "a cell to start on a worker")
    victim = started(two_workers, since)[0]
    os.kill(pids[victim["worker"]], signal.SIGKILL)  # mid-cell: a cell takes over a second
    sweeping.join(120)
    assert not sweeping.is_alive() and "rows" in result
    table = csvrows(out / "results.csv")
    assert sorted((int(r["cell"]), int(r["seed"])) for r in table) == [(c, s) for c in (0, 1) for s in (0, 1)]
    # the killed cell started again on another worker (or the restarted one) and its row is
    # what it would have been had nothing happened
    again = [e["worker"] for e in started(two_workers, since) if e["key"] == victim["key"]]
    assert len(again) >= 2 and len(set(again)) >= 2
    cell = next(c for c in S.expand(plan) if c.name == cell_of(victim))
    alone = S.run_cell(plan, cell, tmp_path / "alone", "sim")
    row = next(r for r in table if (int(r["cell"]), int(r["seed"])) == (cell.index, cell.seed))
    assert row == {k: str(v) for k, v in S._texts(alone).items()}
    assert sorted(p.name for p in (out / "runs").iterdir()) == [c.name for c in S.expand(plan)]


def test_resume_on_the_cluster_runs_only_the_missing_cells(tmp_path, two_workers):
    out = tmp_path / "s"
    whole = api.sweep(SPEC, out=out, client=two_workers)  # a client of the user's, left open
    text = (out / "results.csv").read_text()
    lines = text.splitlines(keepends=True)
    (out / "results.csv").write_text("".join(lines[:4]))  # the header and three rows kept
    since = len(started(two_workers))
    # and by the scheduler's address, as swarm sweep --cluster takes it
    resumed = api.sweep(SPEC, out=out, cluster=two_workers.scheduler.address, resume=True)
    assert (out / "results.csv").read_text() == text and resumed.equals(whole)
    redone = {cell_of(e) for e in started(two_workers, since)}
    assert redone == {c.name for c in S.expand(S.from_dict(SPEC))[3:]}


def test_keep_remote_leaves_run_directories_on_the_workers_and_names_them(tmp_path, two_workers):
    spec = {**SPEC, "seeds": [0], "grid": {"network.loss": [0.0, 0.5]}}
    table = api.sweep(spec, out=tmp_path / "s", client=two_workers, keep_remote=tmp_path / "remote")
    assert list(table["host"]) == [socket.gethostname()] * 2 and table["run_dir"].isna().all()
    for path in table["path"]:
        assert path.startswith(str(tmp_path / "remote" / "s-")) and os.path.isfile(os.path.join(path, "summary.json"))
    assert list((tmp_path / "s" / "runs").iterdir()) == []
    assert list(csvrows(tmp_path / "s" / "results.csv")[0])[-2:] == ["host", "path"]


def test_a_cell_that_fails_on_its_own_is_not_retried_and_the_others_go_on(tmp_path, two_workers):
    def patch(failing_loss):  # in each worker: an "emulated" run is the simulator's, one fails
        from swarm_emulator.experiments.run import runner, sim

        def run(cfg, run_dir, **kw):
            if cfg.network.loss == failing_loss:
                raise runner.RunError("robot 2 (pid 1234) exited unexpectedly with status -9")
            return sim.simulate(cfg, run_dir)

        runner.real_run, runner.run = runner.run, run

    def unpatch():
        from swarm_emulator.experiments.run import runner

        runner.run = runner.__dict__.pop("real_run", runner.run)

    spec = {**SPEC, "seeds": [0], "grid": {"network.loss": [0.0, 0.5, 0.7]}}
    plan, out, seen = S.from_dict(spec), tmp_path / "f", []
    since = len(started(two_workers))
    two_workers.run(patch, 0.5)
    try:
        with pytest.raises(S.CellFailed, match=r"^1 of 3 runs failed, first cell-0001-seed-0 \(network.loss = "
                                               r"0.5\): robot 2 \(pid 1234\) exited .* \(on [^)]+\)$"):
            S.run_sweep(plan, out, "emulator", Cluster(two_workers, status=lambda r, f: seen.append((r, f))))
    finally:
        two_workers.run(unpatch)
    assert [(r["cell"], r["network.loss"]) for r in csvrows(out / "results.csv")] in (
        [("0", "0.0"), ("2", "0.7")], [("2", "0.7"), ("0", "0.0")])  # as they finished
    assert [cell_of(e) for e in started(two_workers, since)].count("cell-0001-seed-0") == 1
    assert seen[-1] == (0, 1) and not (out / "runs" / "cell-0001-seed-0").exists()


def test_an_emulated_cell_too_big_for_every_worker_is_refused_before_anything_runs(tmp_path, two_workers):
    spec = {"base": "fig5_min_variance", "set": {"swarm.n_robots": 30}}
    since = len(started(two_workers))
    with pytest.raises(ClusterError, match=r'cell of 30 robots takes robots=32 .*most: 12.*--resources "robots=N"') as err:
        api.sweep(spec, backend="emulator", out=tmp_path / "e", client=two_workers)
    assert started(two_workers, since) == [] and "\n" not in str(err.value)


def test_an_emulator_sweep_on_workers_without_the_robots_resource_is_refused(tmp_path):
    spec = {"base": "fig5_min_variance", "set": {"swarm.n_robots": 3}}
    # a worker thread of this process, over Dask's in-process transport: no port but the HTTP server's
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address="127.0.0.1:0") as lc, \
            distributed.Client(lc) as client:
        with pytest.raises(ClusterError, match=r"takes robots=5 of a worker and no worker has that many "
                                               r"\(most: 0\); start each worker with --resources"):
            api.sweep(spec, backend="emulator", out=tmp_path / "e", client=client)
        assert api.sweep(spec, out=tmp_path / "s", client=client)["n_alive"].tolist() == [3]  # sim: no resource


@pytest.mark.integration
def test_an_emulated_cell_runs_on_a_worker_and_its_run_directory_comes_back(tmp_path, two_workers,
                                                                          no_process_left_behind):
    spec = {"base": "fig5_min_variance", "set": {"run.duration_s": 3, "swarm.n_robots": 3}}
    table = api.sweep(spec, backend="emulator", out=tmp_path / "e", client=two_workers)
    [row] = table.to_dict("records")
    assert (row["backend"], row["n_alive"]) == ("emulator", 3) and row["H_final"] < row["H_initial"]
    run_dir = tmp_path / "e" / "runs" / "cell-0000-seed-0"
    assert row["run_dir"] == str(run_dir.resolve())
    for name in ("summary.json", "metrics.csv", "pids.json", "logs/router.log", "logs/robot-2.log"):
        assert (run_dir / name).is_file(), name


def _descendants(client) -> list[psutil.Process]:
    """The processes the workers started (a run's router, supervisor, fork server, robots)."""
    return [c for pid in client.run(os.getpid).values() for c in psutil.Process(pid).children(recursive=True)]


@pytest.mark.integration
@pytest.mark.parametrize("how", [signal.SIGINT, signal.SIGKILL], ids=["ctrl-c", "client-killed"])
def test_an_emulated_cell_ends_on_its_worker_when_the_client_is_interrupted_or_dies(
        tmp_path, two_workers, no_process_left_behind, how):
    sweep_file = tmp_path / "e.toml"
    sweep_file.write_text('base = "fig5_min_variance"\n[set]\n"swarm.n_robots" = 3\n"run.duration_s" = 60\n'
                          f'"run.tolerance" = {NEVER_CONVERGES.split("=")[1]}\n')
    assert _descendants(two_workers) == []
    proc = spawn("sweep", str(sweep_file), "--backend", "emulator", "--out", str(tmp_path / "out"),
                 "--cluster", two_workers.scheduler.address, stderr=subprocess.PIPE, text=True)
    try:
        # the run is up on its worker: router, supervisor, fork server and its three robots
        wait_for(lambda: proc.poll() is not None or len(_descendants(two_workers)) >= 6, 90,
                 "the emulated cell's processes")
        assert proc.poll() is None, proc.communicate()[1]
        proc.send_signal(how)  # SIGKILL: nothing cancels; the scheduler sees its client gone
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    if how == signal.SIGINT:
        assert proc.returncode == cli.EXIT_INTERRUPTED and "the cluster's runs were cancelled" in err
    else:
        assert proc.returncode == -signal.SIGKILL
    wait_for(lambda: _descendants(two_workers) == [], 30, "the cell's processes to end")
    assert not (tmp_path / "out" / "runs" / "cell-0000-seed-0").exists()


def test_the_cli_runs_a_sweep_on_the_cluster(tmp_path, two_workers):
    sweep_file = tmp_path / "s.toml"
    sweep_file.write_text('base = "fig5_min_variance"\nseeds = [0, 1]\n[set]\n"run.duration_s" = 3\n'
                          '"swarm.n_robots" = 4\n[grid]\n"network.loss" = [0.0, 0.5]\n')
    r = subprocess.run(swarm_cli("sweep", str(sweep_file), "--out", str(tmp_path / "out"),
                                 "--cluster", two_workers.scheduler.address),
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "on the cluster at tcp://127.0.0.1:" in r.stderr and "(2 workers, 2 threads, robots 12-12)" in r.stderr
    assert "failed 0" in r.stderr  # the progress bar's counts
    assert r.stdout.startswith(f"{tmp_path / 'out'}: 4 runs, ") and "results.csv and figures/" in r.stdout
    table = csvrows(tmp_path / "out" / "results.csv")
    assert [(t["network.loss"], t["seed"]) for t in table] == [("0.0", "0"), ("0.0", "1"), ("0.5", "0"), ("0.5", "1")]
    assert all((tmp_path / "out" / t["run_dir"] / "summary.json").is_file() for t in table)
    assert (tmp_path / "out" / "figures" / "network.loss.png").is_file()


@pytest.mark.parametrize("argv, message", [
    (["--cluster", "nowhere"], "--cluster 'nowhere': expected a scheduler address such as tcp://"),
    (["--cluster", "tcp://127.0.0.1:8786", "--jobs", "2"], "--jobs: not with --cluster"),
    (["--keep-remote"], "--keep-remote: only with --cluster"),
])
def test_bad_cluster_arguments_are_one_line(tmp_path, capsys, argv, message):
    assert cli.main(["sweep", "topology", "--out", str(tmp_path / "o"), *argv]) == cli.EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert err.startswith("swarm sweep: ") and message in err and err.count("\n") == 1
    assert not (tmp_path / "o").exists()


def test_the_api_refuses_what_does_not_go_with_a_cluster_in_one_line_before_anything_is_made(tmp_path):
    # not only the CLI: api.sweep would otherwise drop them unsaid
    spec = {"base": "fig5_min_variance", "seeds": [0], "grid": {"network.loss": [0.0]}}
    with pytest.raises(S.SweepError, match="^--jobs: not with --cluster"):
        api.sweep(spec, out=tmp_path / "a", jobs=2, client="tcp://127.0.0.1:1")
    with pytest.raises(S.SweepError, match="^--jobs: not with --cluster"):
        api.sweep(spec, out=tmp_path / "a", jobs=2, cluster="tcp://127.0.0.1:1")
    with pytest.raises(S.SweepError, match="^--keep-remote: only with --cluster"):
        api.sweep(spec, out=tmp_path / "b", keep_remote=tmp_path / "k")
    with pytest.raises(ValueError, match="^cluster and client: give one"):
        api.sweep(spec, out=tmp_path / "c", cluster="tcp://127.0.0.1:1", client="tcp://127.0.0.1:1")
    with pytest.raises(ClusterError, match="^cluster 'nowhere': expected a scheduler address such as tcp://"):
        api.sweep(spec, out=tmp_path / "d", cluster="nowhere")
    assert not [p for p in tmp_path.iterdir()]


def test_a_scheduler_that_does_not_answer_is_one_line():
    from swarm_emulator.netmodel import session

    address = f"tcp://127.0.0.1:{session.free_port()}"  # nothing listens there
    with pytest.raises(ClusterError, match=rf"^--cluster {address}: no Dask scheduler answered within 1 s$"):
        connection.connect(address, timeout_s=1)


def test_without_the_extra_cluster_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed now fails
    with pytest.raises(ClusterError, match=r'pip install "swarm-emulator\[cluster\]"$'):
        connection.connect("tcp://127.0.0.1:8786")


def test_nothing_imports_dask_unless_a_cluster_is_used():
    code = ("import sys\nfrom swarm_emulator.experiments import api, cli\n"
            "from swarm_emulator.experiments.cluster import connection, swarm, sweep as on_cluster\n"
            "from swarm_emulator.experiments.studies import sweep\nfrom swarm_emulator.experiments.run import runner, sim\n"
            "cli.build_parser().parse_args(['sweep', 'x', '--cluster', 'tcp://h:1'])\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('dask', 'distributed')))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.strip() == "[]", r.stderr
