"""The fork server (experiments/run/forkserver.py): robots forked from a pre-imported parent are
still separate processes, each in its own session with its own log, their exit statuses are the
runner's to see (a crash is -SIGKILL), and no way of ending a run leaves one behind."""

import json
import os
import signal
import threading

import psutil
import pytest

from swarm_emulator.agent import robot
from swarm_emulator.experiments import config as C
from swarm_emulator.experiments.run import children, forkserver
from swarm_emulator.experiments.pytest_plugin import SwarmError
from swarm_emulator.netmodel import session
from swarm_emulator.supervisor.records import read_summary
from helpers import NEVER_CONVERGES

pytestmark = [pytest.mark.integration, pytest.mark.usefixtures("no_process_left_behind")]


def recorded(run_dir):
    """Every process in pids.json but the runner (this test process), as psutil remembers it
    (with its start time, so a recycled pid is not mistaken for it)."""
    pids = json.loads((run_dir / "pids.json").read_text())
    return pids, {name: psutil.Process(pid) for name, pid in pids.items() if name != "runner"}


def _nice(pid, tid) -> int:
    """The niceness of thread ``tid`` of process ``pid`` (/proc's stat, field 19)."""
    with open(f"/proc/{pid}/task/{tid}/stat") as f:
        return int(f.read().rpartition(")")[2].split()[16])


def assert_all_gone(procs, timeout=20):
    gone, alive = psutil.wait_procs(list(procs), timeout=timeout)
    assert not alive, [(p.pid, p.cmdline()) for p in alive]


@pytest.fixture
def handles(monkeypatch):
    """robot id -> the Forked handle the runner holds, for the runs of this test."""
    made = {}
    spawn = forkserver.ForkServer.spawn_many

    def keep(self, requests, timeout=10.0):
        hs = spawn(self, requests, timeout)
        made.update({int(h.args[h.args.index("--id") + 1]): h for h in hs})
        return hs

    monkeypatch.setattr(forkserver.ForkServer, "spawn_many", keep)
    return made


def test_a_run_forks_its_robots_as_processes_of_their_own(swarm, handles):
    cfg = C.load(None, ["swarm.n_robots=4", "run.duration_s=5", NEVER_CONVERGES,
                        'failures=[{at_s = 2.5, robots = [1], mode = "crash"}]'])
    run = swarm(cfg)
    out = run.run_dir
    run.wait_samples(3, timeout=60)
    pids, procs = recorded(out)
    server = pids["fork server"]
    robots = {i: pids[f"robot {i}"] for i in range(4)}
    assert len({os.getpid(), server, *robots.values()}) == 6  # all different
    for i, pid in robots.items():
        p = procs[f"robot {i}"]
        assert p.is_running() and p.ppid() == server  # forked by the server, not spawned by us
        assert os.getsid(pid) == pid and os.getpgid(pid) == pid  # its own session and group
        assert handles[i].pid == pid
        assert (out / "logs" / f"robot-{i}.log").exists()
        # its Python yields to the router, relays and supervisor; zenoh's threads do not
        own = os.getpriority(os.PRIO_PROCESS, 0)
        assert _nice(pid, pid) == own + robot.NICENESS
        assert own in {_nice(pid, t) for t in os.listdir(f"/proc/{pid}/task") if int(t) != pid}
    assert os.getsid(server) == server  # the server too: Ctrl-C reaches only the runner
    s = run.result(timeout=120).summary
    # the runner saw robot 1's SIGKILL as what the crash injection explains, and no other exit
    assert [(f["robot"], f["mode"]) for f in s["failures"]] == [(1, "crash")]
    assert s["alive"] == [0, 2, 3] and s["failed"] is None
    assert handles[1].returncode == -signal.SIGKILL
    assert [handles[i].returncode for i in (0, 2, 3)] == [0, 0, 0]  # the stop command
    assert_all_gone(procs.values())


def test_stopping_a_forked_run_leaves_nothing_behind(swarm):
    run = swarm(C.load(None, ["swarm.n_robots=3", "run.duration_s=60", NEVER_CONVERGES]))
    run.wait_samples(3, timeout=60)
    _, procs = recorded(run.run_dir)
    assert len(procs) == 5  # supervisor, fork server, 3 robots (the fixture's router apart)
    run.stop()  # as Ctrl-C stops the runner
    assert read_summary(run.run_dir)["interrupted"]
    assert_all_gone(procs.values(), timeout=10)


def test_a_killed_fork_server_fails_the_run_and_takes_its_robots(swarm):
    run = swarm(C.load(None, ["swarm.n_robots=3", "run.duration_s=60", NEVER_CONVERGES]))
    run.wait_samples(3, timeout=60)
    pids, procs = recorded(run.run_dir)
    os.kill(pids["fork server"], signal.SIGKILL)
    # each robot had PR_SET_PDEATHSIG: it gets SIGTERM and exits cleanly at once
    assert_all_gone([procs[f"robot {i}"] for i in range(3)], timeout=10)
    with pytest.raises(SwarmError) as failed:
        run.result(timeout=60)
    assert str(failed.value).startswith(f"the run failed: fork server (pid {pids['fork server']}) "
                                        "exited unexpectedly with status -9")
    assert_all_gone(procs.values())


def test_the_fork_server_reports_each_robot_s_exit_status(tmp_path):
    conf = tmp_path / "c.toml"
    C.save(C.load(None, ["swarm.n_robots=2", "run.connect_timeout_s=1"]), conf)
    slow = tmp_path / "slow.toml"  # waits 60 s for a router that is not there
    C.save(C.load(None, ["swarm.n_robots=2", "run.connect_timeout_s=60"]), slow)
    nowhere = f"tcp/127.0.0.1:{session.free_port()}"

    def agent(i, config=conf):
        return ["agent", "--id", str(i), "--run", "x", "--connect", nowhere, "--config", str(config)]

    server = forkserver.ForkServer(tmp_path / "server.log")
    try:
        server.wait_up()
        assert server.info["threads"] <= 2  # numpy's OpenBLAS pool at most; no zenoh thread
        bad_id = server.spawn(agent(7), tmp_path / "bad-id.log")
        bad_arg = server.spawn(["agent", "--no-such-option"], tmp_path / "bad-arg.log")
        unreachable = server.spawn(agent(1), tmp_path / "unreachable.log")
        waiting = server.spawn(agent(0, slow), tmp_path / "waiting.log")
        left = server.spawn(agent(1, slow), tmp_path / "left.log")
        assert len({bad_id.pid, bad_arg.pid, unreachable.pid, waiting.pid, left.pid}) == 5
        assert bad_id.wait(timeout=30) == 2 and "--id must be in [0, 2)" in (tmp_path / "bad-id.log").read_text()
        assert bad_arg.wait(timeout=30) == 2 and "arguments are required" in (tmp_path / "bad-arg.log").read_text()
        # as `swarm agent` says it: one line, status 1
        assert unreachable.wait(timeout=30) == 1
        line = (tmp_path / "unreachable.log").read_text().strip()
        assert "\n" not in line and line.startswith(f"robot 1: cannot reach a router at {nowhere} within 1 s")
        assert os.getsid(waiting.pid) == waiting.pid and waiting.poll() is None
        waiting.kill()  # to its group, through the server
        assert waiting.wait(timeout=10) == -signal.SIGKILL
        proc = psutil.Process(left.pid)
    finally:
        server.close()  # ends the robot still waiting (SIGTERM, then SIGKILL after its grace)
    assert server.proc.returncode == 0
    assert left.poll() is not None and not proc.is_running()


def test_ending_a_robot_whose_fork_server_stopped_answering_is_bounded(tmp_path, monkeypatch):
    monkeypatch.setattr(children, "KILLED_S", 1.0)  # the wait for a killed robot's exit
    conf = tmp_path / "c.toml"  # the robot waits a minute for a router that is not there
    C.save(C.load(None, ["swarm.n_robots=1", "run.connect_timeout_s=60"]), conf)
    nowhere = f"tcp/127.0.0.1:{session.free_port()}"
    server = forkserver.ForkServer(tmp_path / "server.log")
    try:
        server.wait_up()
        robot = server.spawn(["agent", "--id", "0", "--run", "x", "--connect", nowhere, "--config", str(conf)],
                             tmp_path / "robot.log")
        proc = psutil.Process(robot.pid)
        os.kill(server.proc.pid, signal.SIGSTOP)  # from now on it neither signals nor reaps
        ending = threading.Thread(target=children.stop_all, args=([children.Child("robot 0", robot, tmp_path)],),
                                  kwargs={"grace": 1.0})
        ending.start()
        ending.join(timeout=60)  # a hang, not a speed: the bound is grace + children.KILLED_S
        assert not ending.is_alive(), "stop_all still waits for the stopped fork server"
        assert server.proc.returncode == -signal.SIGKILL  # killed, since it no longer answered
        assert robot.returncode == forkserver.EXIT_LOST  # its parent gone, nobody could report it
        assert not proc.is_running() or proc.status() == psutil.STATUS_ZOMBIE
    finally:
        server.close()


@pytest.mark.parametrize("how", ["spawn", "fallback"])
def test_robots_started_with_subprocess(swarm, monkeypatch, capfd, how):
    """run.robot_start = "spawn", or a fork server that does not come up: the robots are
    children of the runner, as before the fork server, and the run is the same."""
    overrides = ["swarm.n_robots=2", "run.duration_s=2", NEVER_CONVERGES]
    if how == "spawn":
        overrides.append('run.robot_start="spawn"')
    else:
        def broken(self, timeout=0):
            self.close()
            raise forkserver.ForkServerError("the fork server did not start (test)")
        monkeypatch.setattr(forkserver.ForkServer, "wait_up", broken)
    run = swarm(C.load(None, overrides))
    run.wait_samples(2, timeout=60)
    pids, procs = recorded(run.run_dir)
    assert "fork server" not in pids
    assert all(procs[f"robot {i}"].ppid() == os.getpid() for i in range(2))
    assert run.result(timeout=60).summary["alive"] == [0, 1]
    said = capfd.readouterr().err
    assert ("starting each robot with subprocess" in said) == (how == "fallback")
