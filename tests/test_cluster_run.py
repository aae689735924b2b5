"""``swarm run --cluster``: one swarm over the two workers of a real local Dask cluster, each
worker standing in for a host (its own router on its own loopback port, its share of the
robots as its own processes), the supervisor and the run directory here."""

import json
import os
import signal
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path

import psutil
import pytest

from swarm_emulator.experiments import api, cli
from swarm_emulator.experiments.cluster import swarm as cluster
from swarm_emulator.experiments.cluster.connection import host_of
from swarm_emulator.experiments import config as C
from swarm_emulator.netmodel import security, session, wire
from swarm_emulator.supervisor.records import read_events, read_summary
from helpers import (NEAR_GRID3_SCENARIO, NEVER_CONVERGES, drain, login, matches_simulation, run_started, swarm_cli,
                     until, wait_for)

pytest_plugins = ["pytester"]


@pytest.fixture(scope="module")
def dask_cluster(tmp_path_factory):
    distributed = pytest.importorskip("distributed")  # a guard: CI installs the [cluster] extra
    # dashboard_address=None would still start the scheduler's HTTP server, on 8787 first,
    # which may be another's on a shared machine: a free loopback port instead
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, scheduler_port=0,
                                  dashboard_address="127.0.0.1:0", host="127.0.0.1",
                                  local_directory=str(tmp_path_factory.mktemp("dask"))) as local:
        yield local


def worker_pids(address: str) -> dict[str, int]:
    import distributed

    with distributed.Client(address, set_as_default=False) as client:
        return client.run(os.getpid)


def ended(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() == psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return True


def recorded_pids(run_dir) -> dict[str, int]:
    """Every process of pids.json but the runner (the test itself), remote ones included."""
    pids = json.loads((run_dir / "pids.json").read_text())
    pids.pop("runner")
    return {name: p if isinstance(p, int) else p["pid"] for name, p in pids.items()}


@pytest.fixture(scope="module")
def two_workers(dask_cluster, tmp_path_factory):
    """The mesh test's run across the two workers, relayed (a relay per worker), and its
    simulation; and the workers' pids, taken before (a worker must be the one that ran)."""
    out = tmp_path_factory.mktemp("cluster-run")
    cfg = C.load(None, NEAR_GRID3_SCENARIO)
    workers = worker_pids(dask_cluster.scheduler_address)
    # through the API, as a user's script would start it (api.emulate(..., cluster=ADDRESS))
    emu = api.emulate(cfg, out=out / "emu", cluster=dask_cluster.scheduler_address, relay=True).summary
    return out / "emu", emu, cfg, workers


@pytest.mark.integration
def test_a_run_across_two_workers_matches_the_simulation_as_the_mesh_test_does(two_workers, tmp_path):
    run_dir, emu, cfg, _ = two_workers
    matches_simulation(emu, cfg, tmp_path / "sim")
    assert emu["delivered"] > 0 and emu["malformed"] == 0 and emu["delay_mean_ms"] > 0
    # each worker's router meshed with the hub here; each worker's logs came back
    hub = (run_dir / "logs" / "router.log").read_text().split("listening on ")[1].split()[0]
    for k in (0, 1):
        assert f"meshed with {hub}" in (run_dir / "logs" / f"router-w{k}.log").read_text()
    assert {f"robot-{i}.log" for i in range(9)} | {"relay-0.log", "relay-1.log"} <= \
        {p.name for p in (run_dir / "logs").iterdir()}


@pytest.mark.integration
def test_robot_i_runs_on_worker_i_mod_2_and_pids_json_and_the_summary_say_host_and_pid(two_workers):
    run_dir, emu, _, workers = two_workers
    first, second = sorted(workers)
    pids = json.loads((run_dir / "pids.json").read_text())
    where = emu["cluster"]["robots"]
    assert sorted(where, key=int) == [str(i) for i in range(9)]
    for i in range(9):
        worker = (first, second)[i % 2]
        assert pids[f"robot {i}"] == {"host": "127.0.0.1", "worker": worker, "pid": where[str(i)]["pid"]}
        assert where[str(i)]["worker"] == worker and where[str(i)]["host"] == "127.0.0.1"
    assert len({where[str(i)]["pid"] for i in range(9)}) == 9
    assert [(w["worker"], w["robots"], w["lost"]) for w in emu["cluster"]["workers"]] == \
        [(first, [0, 2, 4, 6, 8], False), (second, [1, 3, 5, 7], False)]
    # a router and a relay per worker there, on ports of their own; the hub and supervisor here
    routers = [w["router"] for w in emu["cluster"]["workers"]]
    assert len(set(routers)) == 2 and all(r.startswith("tcp/127.0.0.1:") for r in routers)
    assert pids["relay 0"]["worker"] == first and pids["relay 1"]["worker"] == second
    assert isinstance(pids["router"], int) and isinstance(pids["supervisor"], int)
    assert emu["cluster"]["placement"] == cluster.PLACEMENT and emu["cluster"]["lost_workers"] == []


@pytest.mark.integration
def test_the_run_leaves_no_process_on_either_worker(two_workers):
    run_dir, _, _, workers = two_workers
    left = {name: pid for name, pid in recorded_pids(run_dir).items() if not ended(pid)}
    assert not left, f"still running: {left}"
    for address, pid in workers.items():  # and nothing else of theirs: the workers had no children
        assert not psutil.Process(pid).children(recursive=True), address


# ---- secured: swarm run --cluster --secure, and impostors on a worker --------------------

SECURE_SETTLE_S = 4  # the run stays converged this long before it ends: the impostors' window (~1.3 s of it)


def _worker_homes(address: str, run_name: str) -> dict[int, Path]:
    """Each worker's directory of the run whose run directory is named ``run_name``, by the
    worker's place in address order (robot i runs on worker i % 2)."""
    import distributed

    with distributed.Client(address, set_as_default=False) as client:
        local = client.run(lambda dask_worker: dask_worker.local_directory)
    return {k: next(Path(local[w]).glob(f"swarm-run-{run_name}-*")) for k, w in enumerate(sorted(local))}


def _client_endpoint(router_log: Path) -> str:
    """A router's tcp/ endpoint, the first of its "listening on" line."""
    return router_log.read_text().split("listening on ")[1].split()[0].rstrip(",")


@pytest.fixture(scope="module")
def secured(dask_cluster, tmp_path_factory):
    """``swarm run --cluster --secure --relay`` of the mesh test's scenario over the two workers,
    and what impostors achieved while it ran: a client without credentials at worker 0's
    router, and a thief there holding robot 0's credentials, taken from that worker's copy of
    the secrets, putting commands and robot 1's pose and delivery; heard by a listener with
    robot 1's credentials on worker 1's router, where the real robot 1 listens."""
    import zenoh

    out = tmp_path_factory.mktemp("secured") / "secure-run"
    scenario = [*NEAR_GRID3_SCENARIO, f"run.settle_s={SECURE_SETTLE_S}"]
    log = out.parent / "swarm-run.log"
    with open(log, "wb") as fh:
        proc = subprocess.Popen(swarm_cli("run", "--cluster", dask_cluster.scheduler_address, "--secure", "--relay",
                                          "--out", str(out), *[a for kv in scenario for a in ("--set", kv)]),
                                stdout=fh, stderr=subprocess.STDOUT, start_new_session=True)
    seen = {}
    try:
        wait_for(lambda: proc.poll() is not None or run_started(out)(), 90, "the secured run's first samples")
        assert proc.poll() is None, log.read_text()
        homes = _worker_homes(dask_cluster.scheduler_address, out.name)
        seen["secrets"] = {k: {p.name: (stat.S_IMODE(p.stat().st_mode), p.read_text())
                               for p in (home / "secrets").iterdir()} for k, home in homes.items()}
        seen["secret_dirs"] = {stat.S_IMODE((home / "secrets").stat().st_mode) for home in homes.values()}
        run_id = homes[0].name.removeprefix("swarm-run-")
        keys = session.Keys(run_id)
        thieves, victims = (_client_endpoint(homes[k] / "logs" / f"router-w{k}.log") for k in (0, 1))
        try:
            zenoh.open(session.config("client", connect=[thieves], connect_timeout_s=1)).close()
            seen["no_login"] = "admitted"
        except zenoh.ZError:
            seen["no_login"] = "refused"
        # robot 0's own pose family by the ACL (pose/**/0), on a key no robot or relay takes
        # (they subscribe to pose/*/*): the thief's allowed put, which disturbs no one
        own = f"swarm/{run_id}/pose/impostor/flush/0"
        stop = wire.encode_command("stop", time.time())
        seen["forged"] = {b"forged pose", b"forged delivery", stop}
        fifo = lambda: zenoh.handlers.FifoChannel(1 << 14)  # noqa: E731
        with login(victims, homes[1] / "secrets", "robot-1") as victim, \
                login(thieves, homes[0] / "secrets", "robot-0") as thief:
            subs = {"poses": victim.declare_subscriber(security.subtree(keys.pose_all), fifo()),
                    "cmd": victim.declare_subscriber(keys.cmd(1), fifo()),
                    "cmd_all": victim.declare_subscriber(keys.cmd_all, fifo()),
                    "relayed": victim.declare_subscriber(keys.relayed(1), fifo())}
            heard = until(subs["poses"], b"ready", lambda: thief.put(own, b"ready"))  # the thief reaches the victim
            beats = []  # and the supervisor's heartbeat (twice a second) reaches the victim too
            wait_for(lambda: beats.extend(drain(subs["cmd_all"])) or beats, 10, "a heartbeat at worker 1's router")
            thief.put(keys.pose(1), b"forged pose")
            thief.put(keys.relayed(1), b"forged delivery")
            thief.put(keys.cmd(1), stop)
            thief.put(keys.cmd_all, stop)
            # one ordered stream from thief to victim: what got through is ahead of this
            heard += until(subs["poses"], b"flush", lambda: thief.put(own, b"flush"))
            seen["heard"] = {name: drain(sub) for name, sub in subs.items()}
            seen["heard"]["poses"] += heard
            seen["heard"]["cmd_all"] += beats
            for sub in subs.values():
                sub.undeclare()
        seen["live"] = proc.poll() is None
        proc.wait(timeout=120)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)  # as Ctrl-C: it ends the run's processes everywhere
            proc.wait(timeout=90)
    seen["rc"], seen["log"] = proc.returncode, log.read_text()
    seen["left"] = [str(home) for home in homes.values() if (home / "secrets").exists()]
    return out, scenario, seen


@pytest.mark.integration
def test_a_secured_run_across_two_workers_converges_as_the_simulation(secured, tmp_path):
    out, scenario, seen = secured
    assert seen["rc"] == 0 and "converged at" in seen["log"], seen["log"]
    emu = read_summary(out)
    matches_simulation(emu, C.load(None, scenario), tmp_path / "sim")
    # no forged pose or delivery reached a robot or a relay, which would have refused it
    assert emu["malformed"] == 0 and emu["lost"] == [] and emu["delivered"] > 0
    # the hub admits the run's users only and takes the workers' routers on tls/, mutual TLS
    hub = (out / "logs" / "router.log").read_text()
    tls = hub.split(" and ")[1].split()[0]
    assert tls.startswith("tls/127.0.0.1:") and f"users and ACL of {out / 'secrets'}" in hub
    for k in (0, 1):
        worker = (out / "logs" / f"router-w{k}.log").read_text()
        assert f"meshed with {tls}" in worker and "its certificates on tls/" in worker


@pytest.mark.integration
def test_each_worker_gets_only_its_own_processes_secrets_and_drops_them_at_the_end(secured):
    out, _, seen = secured
    for k, files in seen["secrets"].items():
        users = [f"robot-{i}" for i in range(k, 9, 2)] + [f"relay-{k}"]
        assert set(files) == {"passwords", "acl.json", "ca.pem", "router.pem", "router.key", "router.cred",
                              *(f"{u}.cred" for u in users)}
        # its router knows its own clients' passwords only: not the supervisor's, nor the other worker's robots'
        assert [line.split(":")[0] for line in files["passwords"][1].splitlines()] == users
        assert {mode for mode, _ in files.values()} == {0o600}
    assert seen["secret_dirs"] == {0o700} and seen["left"] == []
    assert (out / "secrets" / "supervisor.cred").is_file()  # the run's full set stays here


@pytest.mark.integration
def test_impostors_on_a_worker_cannot_log_in_command_or_forge_poses_and_deliveries(secured):
    _, _, seen = secured
    heard = seen["heard"]
    assert seen["no_login"] == "refused"
    assert not {payload for pairs in heard.values() for _, payload in pairs} & seen["forged"]
    # while the listener heard the run itself across the mesh: every robot's poses, the
    # supervisor's commands, relay 1's deliveries; all of it while the run went on
    assert {session.key_id(key) for key, payload in heard["poses"] if payload not in (b"ready", b"flush")} == set(range(9))
    assert heard["cmd_all"] and all(wire.decode_command(payload) for _, payload in heard["cmd_all"])
    assert heard["relayed"] and seen["live"]


def _in_background(cfg, run_dir, address, stop=None):
    """cluster.run in a thread: the thread, and a dict that gets its "summary" or "error"."""
    outcome = {}

    def go():
        try:
            outcome["summary"] = cluster.run(cfg, run_dir, address, stop=stop)
        except BaseException as exc:  # noqa: BLE001 - the test looks at what it was
            outcome["error"] = exc

    thread = threading.Thread(target=go)
    thread.start()
    return thread, outcome


@pytest.mark.integration
def test_a_worker_killed_mid_run_loses_its_robots_and_ctrl_c_then_leaves_no_process(dask_cluster, tmp_path):
    cfg = C.load(None, ["swarm.n_robots=4", "environment.resolution=40", NEVER_CONVERGES,
                        "run.duration_s=60"])
    run_dir, stop = tmp_path / "emu", threading.Event()
    runner, outcome = _in_background(cfg, run_dir, dask_cluster.scheduler_address, stop)
    try:
        wait_for(run_started(run_dir), 60, "the run's first samples")
        listed = json.loads((run_dir / "pids.json").read_text())
        victim = listed["robot 1"]["worker"]
        killed = time.time()
        os.kill(worker_pids(dask_cluster.scheduler_address)[victim], signal.SIGKILL)
        # robots 1 and 3 ran there: lost as robots that died unasked; 0 and 2 go on
        wait_for(lambda: {e["robot"] for e in read_events(run_dir / "events.jsonl")
                          if e["event"] == "robot_lost"} == {1, 3}, 20, "robots 1 and 3 lost")
        # and its processes end (their pipes to the worker close)
        theirs = [p["pid"] for p in listed.values() if isinstance(p, dict) and p["worker"] == victim]
        wait_for(lambda: all(ended(p) for p in theirs), 20, "the lost worker's processes to end")
        gone = time.time() - killed
        events = read_events(run_dir / "events.jsonl")
        t0 = next(e["t0_unix"] for e in events if e["event"] == "run_start")
        print(f"worker killed: robots lost {[round(1e3 * (t0 + e['t'] - killed)) for e in events if e['event'] == 'robot_lost']} "
              f"ms after the kill; its {len(theirs)} processes gone within {gone:.2f} s")
    finally:
        stop.set()  # as Ctrl-C does, at once: the client may not have seen the worker go yet
        stopping = time.monotonic()
        runner.join(timeout=90)
    assert isinstance(outcome.get("error"), KeyboardInterrupt), outcome
    # it did not wait for the lost worker's task (that never ends) as for the other's
    assert time.monotonic() - stopping < cluster.TEARDOWN_S / 2
    summary = read_summary(run_dir)
    assert summary["interrupted"] and summary["lost"] == [1, 3] and sorted(summary["alive"]) == [0, 2]
    assert [(x["worker"], x["robots"]) for x in summary["cluster"]["lost_workers"]] == [(victim, [1, 3])]
    # the killed worker's router and fork server see their stdin close and end its robots; the
    # other worker's host task ends its own, and the runner its supervisor and hub
    pids = recorded_pids(run_dir)
    lost_host = {f"router w{k}" for k in (0, 1)} & {n for n, p in json.loads((run_dir / "pids.json").read_text()).items()
                                                    if isinstance(p, dict) and p["worker"] == victim}
    assert {"robot 1", "robot 3"} <= set(pids) and len(lost_host) == 1  # the lost worker's are listed too
    wait_for(lambda: all(ended(p) for p in pids.values()), 20, f"every process of {pids} to end")


# A user's suite written for one host, pointed at the cluster by SWARM_CLUSTER alone (the
# plugin's swarm fixture): a robot crashed through the handle is lost, not a failure; one
# killed unasked fails the run naming it and its worker.
USERS_SUITE = """
import json
import os
import signal

import pytest

from swarm_emulator.experiments.cluster.connection import ClusterError
from swarm_emulator.experiments.pytest_plugin import SwarmError

TINY = {"swarm.n_robots": 2, "environment.resolution": 40, "run.tolerance": 1e-12, "run.duration_s": 60}


def test_a_robot_crashed_is_lost_and_one_killed_unasked_fails_the_run(swarm):
    run = swarm("fig5_min_variance", TINY)
    assert run.cluster == os.environ["SWARM_CLUSTER"] and "on tcp://" in repr(run)
    assert run.wait_started(timeout=60)["robots"] == 2
    run.inject(0, "crash")  # through the router here, to a robot on a worker
    assert run.wait_lost(0, timeout=20)["by"] == "liveliness"
    pids = run.pids()
    robot = pids["robot 1"]
    assert isinstance(pids["supervisor"], int) and robot["host"] == "127.0.0.1"
    assert pids["robot 0"]["worker"] != robot["worker"]
    os.kill(robot["pid"], signal.SIGKILL)  # a local pid: the cluster's workers run on this machine
    with pytest.raises(SwarmError, match=rf"^the run failed: robot 1 on worker {robot['worker']} "
                                         rf"\\(pid {robot['pid']}\\) exited unexpectedly with status -9"):
        run.result(timeout=90)
    with open("run_dir", "w") as fh:
        fh.write(str(run.run_dir))


def test_a_run_goes_where_its_own_arguments_say(swarm):
    with pytest.raises(ClusterError, match="^cluster 'nowhere': expected a scheduler address"):
        swarm("fig5_min_variance", TINY, cluster="nowhere")
    with pytest.raises(ValueError, match="^connect and cluster: "):
        swarm("fig5_min_variance", TINY, connect="tcp/127.0.0.1:1", cluster=os.environ["SWARM_CLUSTER"])
"""


@pytest.mark.integration
def test_a_users_suite_runs_its_swarm_fixtures_on_the_cluster_that_swarm_cluster_names(
        dask_cluster, pytester, monkeypatch):
    import distributed

    with distributed.Client(dask_cluster.scheduler_address, set_as_default=False) as client:
        client.wait_for_workers(2, timeout=60)  # one killed by a test before is back
    pytester.makepyfile(test_user=USERS_SUITE)
    monkeypatch.setenv("SWARM_CLUSTER", dask_cluster.scheduler_address)
    result = pytester.runpytest_inprocess("-p", "no:cacheprovider")
    result.assert_outcomes(passed=2)  # and no process left behind: the fixture checks it
    pids = recorded_pids(pytester.path / (pytester.path / "run_dir").read_text())
    assert {"robot 0", "robot 1", "router", "supervisor"} <= set(pids)
    assert all(ended(p) for p in pids.values())


@pytest.mark.parametrize("argv, env, line", [
    # the option wins: the variable's address, which nothing answers, is never asked
    (["--swarm-cluster", "nowhere"], "tcp://127.0.0.1:1",
     "ERROR: --swarm-cluster 'nowhere': expected a scheduler address such as tcp://10.0.0.5:8786"),
    ([], "nowhere", "ERROR: SWARM_CLUSTER 'nowhere': expected a scheduler address such as tcp://10.0.0.5:8786"),
    (["--swarm-cluster", ""], "nowhere", None),  # empty: this host, whatever the variable says
    (["--swarm-cluster", "tcp://127.0.0.1:1"], "", "ERROR: --swarm-cluster needs Dask's distributed, which is "
                                                    'not installed: pip install "swarm-emulator[cluster]"'),
], ids=["option-wins", "variable", "empty-option", "no-extra"])
def test_a_suites_cluster_that_cannot_be_used_ends_the_session_in_one_line(pytester, monkeypatch, argv, env, line):
    pytester.makepyfile(test_nothing="def test_nothing():\n    pass\n")
    monkeypatch.setenv("SWARM_CLUSTER", env)
    if "needs Dask" in (line or ""):
        monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed now fails
    result = pytester.runpytest_inprocess("-p", "no:cacheprovider", *argv)
    if line is None:
        result.assert_outcomes(passed=1)
    else:
        assert result.ret == pytest.ExitCode.USAGE_ERROR
        assert [x for x in result.stderr.lines if x.strip()] == [line]


@pytest.mark.integration
def test_a_client_killed_leaves_no_process_on_the_workers(dask_cluster, tmp_path):
    run_dir = tmp_path / "emu"
    client = subprocess.Popen(
        swarm_cli("run", "--cluster", dask_cluster.scheduler_address, "--out", str(run_dir),
                  "--set", "swarm.n_robots=2", "--set", "environment.resolution=40",
                  "--set", NEVER_CONVERGES, "--set", "run.watchdog_s=2"),
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        wait_for(run_started(run_dir), 60, "the run's first samples")
    finally:
        client.kill()  # the client alone, as a crash would end it
        client.wait()
    pids = recorded_pids(run_dir)
    assert {name for name in pids if name.startswith("robot")} == {"robot 0", "robot 1"}
    # the hosts hear no beat and end theirs within run.watchdog_s; the hub sees its pipe close
    # and the supervisor gives up on it
    killed = time.time()
    wait_for(lambda: all(ended(p) for p in pids.values()), 30, f"every process of {pids} to end")
    print(f"client killed: all {len(pids)} recorded processes gone within {time.time() - killed:.2f} s "
          f"(watchdog 2 s)")


def test_without_distributed_run_cluster_says_how_to_install_it(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed now fails
    assert cli.main(["run", "--cluster", "tcp://127.0.0.1:8786", "--out", str(tmp_path / "r")]) == cli.EXIT_BAD_INPUT
    err = capsys.readouterr().err.strip()
    assert err == ('swarm run: --cluster needs Dask\'s distributed, which is not installed: '
                   'pip install "swarm-emulator[cluster]"')
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("args, named", [(["--cluster", "8786"], "--cluster '8786'"),
                                         (["--cluster", "tcp://h:1", "--connect", "tcp/h:7447"],
                                          "--cluster with --connect:"),
                                         (["--cluster", "tcp://h:1", "--routers", "2"], "--cluster with --routers:")])
def test_run_cluster_refuses_what_it_cannot_do_in_one_line_naming_it(args, named, tmp_path, capsys):
    pytest.importorskip("distributed")
    assert cli.main(["run", *args, "--out", str(tmp_path / "r")]) == cli.EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and named in err


def test_a_scheduler_that_does_not_answer_is_one_line_before_the_run_directory_is_made(tmp_path, capsys):
    pytest.importorskip("distributed")
    from swarm_emulator.netmodel import session

    address = f"tcp://127.0.0.1:{session.free_port()}"  # nothing listens there
    argv = ["run", "--cluster", address, "--set", "run.connect_timeout_s=1", "--out", str(tmp_path / "r")]
    assert cli.main(argv) == cli.EXIT_BAD_INPUT
    assert capsys.readouterr().err == f"swarm run: --cluster {address}: no Dask scheduler answered within 1 s\n"
    assert not (tmp_path / "r").exists()
    # a tls:// one without a client certificate in Dask's configuration: Dask itself would raise
    # a TypeError from deep within, and its half-made client hang 30 s at exit
    assert cli.main(["run", "--cluster", "tls://127.0.0.1:1", "--out", str(tmp_path / "r")]) == cli.EXIT_BAD_INPUT
    assert capsys.readouterr().err == ("swarm run: --cluster tls://127.0.0.1:1: a tls:// scheduler needs a client "
                                       "certificate in Dask's configuration (distributed.comm.tls.ca-file, "
                                       "client.cert and client.key)\n")
    assert not (tmp_path / "r").exists()


def test_robot_i_goes_to_worker_i_mod_w_of_the_workers_sorted_by_address_and_spare_workers_get_none():
    shares = cluster.assign(["tcp://10.0.0.9:1", "tcp://10.0.0.1:1", "tcp://10.0.0.5:1"], 7)
    assert [(s.worker, s.index, s.of, s.robots) for s in shares] == [
        ("tcp://10.0.0.1:1", 0, 3, (0, 3, 6)), ("tcp://10.0.0.5:1", 1, 3, (1, 4)),
        ("tcp://10.0.0.9:1", 2, 3, (2, 5))]
    assert [s.robots for s in cluster.assign(["tcp://b:1", "tcp://a:1", "tcp://c:1"], 2)] == [(0,), (1,)]
    assert host_of("tcp://127.0.0.1:4567") == "127.0.0.1" and host_of("tls://[::1]:8786") == "::1"
