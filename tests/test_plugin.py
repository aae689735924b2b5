"""The pytest plugin (experiments/pytest_plugin.py) as a user's own suite meets it: a test file in
a directory of its own, outside this repository's tests, run by a pytest of its own (a
subprocess, which finds the plugin by its entry point alone), with tiny emulated runs. Outside
it we check that nothing it started is left: every process descended from it is adopted by this
one while it runs (PR_SET_CHILD_SUBREAPER), so nothing can slip away to init unseen."""

import contextlib
import ctypes
import json
import math
import socket
import subprocess
import sys
from pathlib import Path

import psutil
import pytest

pytest_plugins = ["pytester"]

pytestmark = pytest.mark.integration

USER_TESTS = '''
import csv
import json
import math
import os
import signal
import subprocess
import sys

import pytest
import zenoh

from swarm_emulator.experiments.pytest_plugin import SwarmError
from swarm_emulator.netmodel import session
from swarm_emulator.supervisor.records import METRICS_COLUMNS

TINY = {"swarm.n_robots": 3, "run.duration_s": 4, "environment.resolution": 40}


def note(**fields):  # what the suite outside checks afterwards
    with open("seen.jsonl", "a") as fh:
        fh.write(json.dumps(fields) + "\\n")


def test_a_client_reaches_the_router(zenoh_router):
    note(endpoint=zenoh_router)
    assert zenoh_router.startswith("tcp/127.0.0.1:")
    with zenoh.open(session.config("client", connect=[zenoh_router])) as z:
        assert z.info.routers_zid()


def test_a_crashed_robot_is_lost_and_the_others_carry_on(swarm):
    run = swarm("fig5_min_variance", TINY)
    note(endpoint=run.endpoint, run_dir=str(run.run_dir))
    assert run.wait_started(timeout=60)["robots"] == 3
    run.inject(1, "crash")
    lost = run.wait_lost(1, timeout=20)
    assert lost["event"] == "robot_lost" and lost["by"] == "liveliness"
    with pytest.raises(TimeoutError, match="^event 'no_such_event' with robot = 1: not within 0.2 s"):
        run.wait_event("no_such_event", timeout=0.2, robot=1)
    result = run.result(timeout=90)
    summary = result.summary
    assert summary["kind"] == "emulator" and summary["failed"] is None and summary["n_robots"] == 3
    assert 1 in summary["lost"] and 1 not in summary["alive"]
    assert result.metrics["n_alive"].iloc[-1] == len(summary["alive"])
    with pytest.raises(SwarmError, match="the run is over"):
        run.inject(0, "freeze")


def test_a_run_stopped_early_ends_cleanly(swarm):
    run = swarm("fig5_min_variance", {**TINY, "run.duration_s": 60, "run.tolerance": 1e-12})
    note(endpoint=run.endpoint, run_dir=str(run.run_dir))
    run.wait_started(timeout=60)
    run.inject(2, "freeze")
    run.stop()
    summary = run.result(timeout=1).summary
    assert summary["interrupted"] is True and summary["t_end"] < 30
    with pytest.raises(SwarmError, match="without converging .it was interrupted"):
        run.wait_converged(timeout=1)


def test_a_robot_killed_by_its_pid_fails_the_run_and_is_named(swarm):
    run = swarm("fig5_min_variance", {**TINY, "run.duration_s": 60, "run.tolerance": 1e-12})
    note(endpoint=run.endpoint, run_dir=str(run.run_dir))
    with pytest.raises(ValueError, match="^n = 0: expected a number of samples >= 1"):
        run.wait_samples(0)
    run.wait_started(timeout=60)
    pids = run.pids()  # every process of the run, the router the handle started too; not this one
    assert sorted(pids) == ["fork server", "robot 0", "robot 1", "robot 2", "router", "supervisor"]
    assert os.getpid() not in pids.values() and len(set(pids.values())) == 6
    third = run.wait_samples(3, timeout=60)
    assert list(third) == list(METRICS_COLUMNS) and third["n_alive"] == 3.0
    with open(run.run_dir / "metrics.csv", newline="") as fh:  # the third row, whatever came since
        row = list(csv.DictReader(fh))[2]
    assert {k: third[k] for k, v in row.items() if v} == {k: float(v) for k, v in row.items() if v}
    assert all(math.isnan(third[k]) for k, v in row.items() if not v)
    assert run.pids() == pids
    os.kill(pids["robot 1"], signal.SIGKILL)
    with pytest.raises(SwarmError, match=rf"^the run failed: robot 1 \\(pid {pids['robot 1']}\\) exited "
                                         rf"unexpectedly with status {-signal.SIGKILL}: "):
        run.result(timeout=60)
    with pytest.raises(SwarmError, match="^1000000 samples of the run .*: the run ended first .it failed: robot 1"):
        run.wait_samples(10**6, timeout=60)


def test_a_failed_run_says_why_at_once(swarm, zenoh_router):
    run = swarm("fig5_min_variance", {**TINY, "run.startup_timeout_s": 0.01}, connect=zenoh_router)
    note(endpoint=run.endpoint, run_dir=str(run.run_dir))
    assert run.endpoint == zenoh_router
    with pytest.raises(SwarmError, match="^the start of the run .*: the run ended first .it failed: supervisor"):
        run.wait_started(timeout=120)
    with pytest.raises(SwarmError, match="^the run failed: supervisor exited with status 1: .*did not come up"):
        run.result()
    with pytest.raises(SwarmError, match="^1 sample of the run .*: the run ended first .it failed: supervisor"):
        run.wait_samples(1)
    # on a router of the test's: no "router" among the run's processes
    assert sorted(run.pids()) == ["fork server", "robot 0", "robot 1", "robot 2", "supervisor"]


def test_a_process_left_running_is_reported_and_killed(no_process_left_behind):
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
    note(pid=sleeper.pid)
'''


@contextlib.contextmanager
def adopting_orphans():
    """This process adopts every orphaned descendant while the block runs (Linux)."""
    libc = ctypes.CDLL(None, use_errno=True)
    PR_SET_CHILD_SUBREAPER = 36
    if libc.prctl(PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0) != 0:
        pytest.skip("cannot become a child subreaper here")
    try:
        yield
    finally:
        libc.prctl(PR_SET_CHILD_SUBREAPER, 0, 0, 0, 0)


def describe(p: psutil.Process) -> tuple:
    try:
        return p.pid, p.status(), " ".join(p.cmdline())
    except psutil.Error:  # a zombie has no command line; a process gone has nothing
        return p.pid, "gone or zombie"


def refuses_connections(endpoint: str) -> bool:
    host, _, port = endpoint.removeprefix("tcp/").rpartition(":")
    with socket.socket() as s:
        return s.connect_ex((host, int(port))) != 0


def test_a_users_suite_gets_the_fixtures_and_leaves_nothing_running(pytester):
    pytester.makepyfile(test_user=USER_TESTS)
    me = psutil.Process()
    before = {p.pid for p in me.children(recursive=True)}
    with adopting_orphans():
        result = pytester.runpytest_subprocess("-p", "no:cacheprovider", "-rA", timeout=600)
        left = [p for p in me.children(recursive=True) if p.pid not in before]
        described = [describe(p) for p in left]
        for p in left:
            with contextlib.suppress(psutil.NoSuchProcess):
                p.kill()
        psutil.wait_procs(left, timeout=10)
    text = result.stdout.str()
    result.assert_outcomes(passed=6, errors=1)  # the last test's teardown reports its process
    assert "ERROR at teardown of test_a_process_left_running_is_reported_and_killed" in text
    assert "processes left behind (killed now)" in text and "time.sleep(120)" in text
    assert not left, f"outlived the user's suite (or were left unreaped): {described}"
    seen = [json.loads(line) for line in (pytester.path / "seen.jsonl").read_text().splitlines()]
    assert len(seen) == 6
    assert all(refuses_connections(s["endpoint"]) for s in seen if "endpoint" in s)
    assert not psutil.pid_exists(seen[-1]["pid"])
    for s in seen:
        if "run_dir" in s:  # every process of the run (the runner was the inner pytest), by its own record
            pids = json.loads((Path(s["run_dir"]) / "pids.json").read_text())
            assert "robot 2" in pids and not [name for name, pid in pids.items() if psutil.pid_exists(pid)]


def test_importing_the_plugin_loads_nothing_of_the_package():
    code = ("import sys; import swarm_emulator.experiments.pytest_plugin; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in "
            "('zenoh', 'psutil', 'numpy', 'pandas', 'swarm_emulator')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.split() == ["['swarm_emulator',", "'swarm_emulator.experiments',",
                                  "'swarm_emulator.experiments.pytest_plugin']"]


def test_the_samples_read_while_metrics_csv_is_written(tmp_path):
    """wait_samples' reading of metrics.csv: whole rows only (csv ends them with \\r\\n), numbers
    as floats, an empty cell NaN; nothing before the file exists."""
    from swarm_emulator.experiments.pytest_plugin import _metrics_rows

    path = tmp_path / "metrics.csv"
    assert _metrics_rows(path) == []
    path.write_bytes(b"t,H_alpha,n_alive\r\n")
    assert _metrics_rows(path) == []
    path.write_bytes(b"t,H_alpha,n_alive\r\n0.0,,3\r\n0.1,0.25,3\r\n0.2,0.2")  # the last one torn
    rows = _metrics_rows(path)
    assert len(rows) == 2 and math.isnan(rows[0]["H_alpha"])
    assert {k: v for k, v in rows[0].items() if k != "H_alpha"} == {"t": 0.0, "n_alive": 3.0}
    assert rows[1] == {"t": 0.1, "H_alpha": 0.25, "n_alive": 3.0}
