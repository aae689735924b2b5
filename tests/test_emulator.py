"""Integration tests: a real local zenoh router, real robot and supervisor processes.

Waits are on events (a router's "listening" line, liveliness tokens, process exits), never on
fixed sleeps. After every test no process started by it may remain.
"""

import json
import math
import signal
import subprocess
import threading
import time

import msgpack
import numpy as np
import psutil
import pytest
import zenoh

from swarm_emulator.experiments import config as C
from swarm_emulator.experiments import runner
from swarm_emulator.supervisor.records import read_trajectories
from swarm_emulator.experiments.sim import simulate
from swarm_emulator.netmodel import session, wire
from swarm_emulator.supervisor.records import read_events, read_metrics
from helpers import GRID3, swarm_cli

pytestmark = pytest.mark.integration



@pytest.fixture(autouse=True)
def no_process_left_behind():
    me = psutil.Process()
    before = {p.pid for p in me.children(recursive=True)}
    yield
    left = [p for p in me.children(recursive=True) if p.pid not in before]
    gone, alive = psutil.wait_procs(left, timeout=10)
    for p in alive:
        p.kill()
    assert not alive, f"processes left behind: {[(p.pid, p.cmdline()) for p in alive]}"


def emulate(tmp_path, overrides, **kw):
    cfg = C.load(None, overrides)
    out = tmp_path / "emu"
    return cfg, out, runner.run(cfg, out, **kw)


def spawn(*args, **kw):
    """A CLI process in its own session, as the runner starts them (so stop_all can end its group)."""
    return subprocess.Popen(swarm_cli(*args), start_new_session=True, **kw)


def wait_for(predicate, timeout, what):
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.02)


def test_voronoi_emulation_matches_the_reference_simulation(tmp_path):
    start = GRID3 + np.random.default_rng(1).uniform(-0.08, 0.08, GRID3.shape)
    overrides = ["swarm.n_robots=9", 'control.law="voronoi"', "control.gain=20",
                 'environment.density="uniform"', f"swarm.initial={start.tolist()}",
                 "run.tolerance=1e-3", "run.duration_s=40"]
    cfg, out, emu = emulate(tmp_path, overrides)
    (tmp_path / "sim").mkdir()
    ref = simulate(cfg, tmp_path / "sim")
    assert emu["converged"] and ref["converged"]
    a = np.array([emu["final_positions"][str(i)] for i in range(9)])
    b = np.array([ref["final_positions"][str(i)] for i in range(9)])
    assert np.abs(a - b).max() < 0.02
    assert emu["alive"] == list(range(9)) and emu["dropped_loss"] == emu["dropped_range"] == 0
    assert emu["delivered"] > 0 and emu["malformed"] == 0
    assert (out / "recording.rrd").read_bytes()[:4] == b"RRF2"  # a rerun recording
    t = read_metrics(out / "metrics.csv")["t"]
    assert t[0] < 0.05 and np.diff(t).min() > 0.5 / cfg.run.metrics_hz  # on schedule, no bursts
    for f in ("config.toml", "summary.json", "metrics.csv", "events.jsonl", "recording.rrd",
              "trajectories.csv"):
        assert (out / f).stat().st_size > 0


def test_consensus_at_the_weighted_centroid(tmp_path):
    cfg, out, s = emulate(tmp_path, ["control.alpha=1.0", "control.gain=5", "swarm.n_robots=6",
                                     "run.duration_s=20"])
    assert s["converged"]
    final = np.array(list(s["final_positions"].values()))
    assert np.ptp(final, axis=0).max() < 0.01  # all at one point: by symmetry of phi, (.5, .5)
    assert np.abs(final.mean(axis=0) - 0.5).max() < 0.01


def test_a_range_limited_run_uses_only_neighbours_in_range(tmp_path):
    radius, speed, stale = 0.3, 0.05, 0.3
    cfg, out, s = emulate(tmp_path, [f"network.range={radius}", f"network.staleness_s={stale}",
                                     f"control.max_speed={speed}", "run.duration_s=8"])
    assert s["dropped_range"] > 0 and s["delivered"] > 0
    # A neighbour was within range when its pose was sent; by the supervisor's sample both may
    # have moved for at most the staleness time plus a poll and a sample period each.
    slack = 2 * speed * (stale + 0.2)
    rows = csvrows(out / "trajectories.csv")
    at = {(r["t"], int(r["id"])): np.array([float(r["x"]), float(r["y"])]) for r in rows}
    pairs = 0
    for r in rows:
        for j in map(int, r["neighbors"].split()):
            if (r["t"], j) in at:
                d = np.linalg.norm(at[(r["t"], int(r["id"]))] - at[(r["t"], j)])
                assert d <= radius + slack, (r, j, d)
                pairs += 1
    assert pairs > 0
    # and out-of-range robots were really out of the neighbour sets: someone had fewer than all
    assert min(len(r["neighbors"].split()) for r in rows) < cfg.swarm.n_robots - 1


def csvrows(path):
    import csv

    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_measured_loss_and_delay_match_the_configuration(tmp_path):
    loss, latency, jitter = 0.3, 50.0, 10.0
    cfg, out, s = emulate(tmp_path, [f"network.loss={loss}", f"network.latency_ms={latency}",
                                     f"network.jitter_ms={jitter}", "run.duration_s=8",
                                     "swarm.n_robots=6"])
    decided = s["delivered"] + s["dropped_loss"]
    assert decided > 1500
    sigma = math.sqrt(loss * (1 - loss) / decided)
    assert abs(s["dropped_loss"] / decided - loss) < 4 * sigma
    # delay = configured latency + jitter + up to one network.poll_ms of sampling (uniform)
    poll = cfg.network.poll_ms
    n = s["delivered"]
    se = math.sqrt(jitter ** 2 + poll ** 2 / 12) / math.sqrt(n)
    assert latency - 4 * se <= s["delay_mean_ms"] <= latency + poll + 5.0 + 4 * se
    assert jitter * 0.9 <= s["delay_std_ms"] <= math.sqrt(jitter ** 2 + poll ** 2 / 12) * 1.1 + 0.5


def test_crashing_three_of_ten_robots(tmp_path):
    cfg, out, s = emulate(tmp_path, ['control.law="voronoi"', "control.gain=20",
                                     'failures=[{at_s = 5.0, robots = [2, 5, 7], mode = "crash"}]',
                                     "run.duration_s=30"])
    assert s["alive"] == [0, 1, 3, 4, 6, 8, 9] and len(s["final_positions"]) == 7
    events = read_events(out / "events.jsonl")
    detected = {e["robot"]: e for e in events if e["event"] == "failure_detected"}
    assert set(detected) == {2, 5, 7} and all(e["by"] == "liveliness" for e in detected.values())
    assert all(0 <= e["latency_s"] < 1.0 for e in detected.values())
    assert s["undetected"] == []
    m = read_metrics(out / "metrics.csv")
    after = m["t"] > 5.0 + 0.5
    assert (m["n_alive"][after] == 7).all()
    # the survivors re-cover: H of the seven falls again after the failure ...
    H_after_failure = m["H_alpha"][after][0]
    assert s["H_final"] < 0.9 * H_after_failure
    assert s["converged"]
    # ... to where the reference simulator takes seven robots from where they were
    traj = read_trajectories(out / "trajectories.csv")
    survivors = [int(i) for i in s["alive"]]
    start = [traj[i][traj[i][:, 0] > 5.5][0, 1:].tolist() for i in survivors]
    ref_cfg = C.load(None, ['control.law="voronoi"', "control.gain=20", "swarm.n_robots=7",
                            f"swarm.initial={start}"])
    (tmp_path / "sim").mkdir()
    ref = simulate(ref_cfg, tmp_path / "sim")
    assert s["H_final"] == pytest.approx(ref["H_final"], rel=0.02)


def test_freeze_silent_and_stop_are_detected(tmp_path):
    failures = ('failures=[{at_s = 2.0, robots = [1], mode = "freeze"}, '
                '{at_s = 2.0, robots = [2], mode = "silent"}, {at_s = 2.0, robots = [3], mode = "stop"}]')
    cfg, out, s = emulate(tmp_path, [failures, "swarm.n_robots=5", "run.duration_s=6"])
    by = {f["robot"]: (f["mode"], f["by"]) for f in s["failures"]}
    assert by == {1: ("freeze", "telemetry"), 2: ("silent", "telemetry"), 3: ("stop", "liveliness")}
    assert s["alive"] == [0, 1, 2, 4]
    traj = read_trajectories(out / "trajectories.csv")
    frozen = traj[1][traj[1][:, 0] > 2.5]
    assert np.ptp(frozen[:, 1:], axis=0).max() == 0.0  # robot 1 never moved again
    others_seen = {int(j) for r in csvrows(out / "trajectories.csv") if float(r["t"]) > 4.0
                   for j in r["neighbors"].split()}
    assert 2 not in others_seen and 1 in others_seen  # silent is forgotten, frozen still heard


def test_malformed_messages_are_counted_and_dropped(tmp_path):
    router = runner.start_router(tmp_path, f"tcp/127.0.0.1:{session.free_port()}")
    endpoint = router.endpoint
    result = {}
    cfg = C.load(None, ["swarm.n_robots=4", "run.duration_s=6"])
    thread = threading.Thread(target=lambda: result.update(
        s=runner.run(cfg, tmp_path / "emu", connect=endpoint, run_id="fuzz")))
    try:
        thread.start()
        keys = session.Keys("fuzz")
        with zenoh.open(session.config("client", connect=[endpoint])) as z:
            live = z.liveliness().declare_subscriber(keys.robot_alive_all, zenoh.handlers.FifoChannel(64),
                                                     history=True)
            sup = z.liveliness().declare_subscriber(keys.supervisor_alive, zenoh.handlers.FifoChannel(8),
                                                    history=True)
            up = set()
            wait_for(lambda: up.update(session.key_id(x.key_expr) for x in iter(live.try_recv, None))
                     or len(up) == 4, 60, "4 robots alive")
            wait_for(lambda: sup.try_recv() is not None, 60, "the supervisor alive")  # tokens come
            sup.undeclare()  # after the subscribers, so everyone is listening now
            good = wire.encode_pose(1, 10**6, time.time(), (0.5, 0.5))
            bad_poses = [b"", b"\xff\x00garbage", msgpack.packb([1, 2, 3]),
                         msgpack.packb({"v": 2, "id": 1, "seq": 1, "t": time.time(), "p": [0.5, 0.5]}),
                         msgpack.packb({"v": 1, "id": 1, "seq": 1, "t": time.time(), "p": [math.nan, 0.5]}),
                         msgpack.packb({"v": 1, "id": True, "seq": 1, "t": time.time(), "p": [0.5, 0.5]}),
                         b"x" * 5000]
            for payload in bad_poses:
                z.put(keys.pose(1), payload)
            z.put(keys.pose(3), good)  # a valid pose on another robot's key: foreign
            z.put("swarm/fuzz/pose/99", wire.encode_pose(99, 1, time.time(), (0.5, 0.5)))
            bad_cmds = [b"\x00", msgpack.packb({"v": 2, "cmd": "crash", "t": time.time()}),
                        msgpack.packb({"v": 1, "cmd": "explode", "t": time.time()}),
                        msgpack.packb({"v": 1, "cmd": "crash", "t": math.nan})]
            for payload in bad_cmds:
                z.put(keys.cmd_all, payload)
            z.put(keys.truth(0), b"\x93nonsense")
            live.undeclare()
        thread.join(timeout=120)
        assert not thread.is_alive()
    finally:
        runner.stop_all([router])
    s = result["s"]
    assert s["alive"] == [0, 1, 2, 3]  # nobody died
    # each of the 4 robots heard every bad pose (the 7, the foreign-key one, id 99) and command
    expected = 4 * (len(bad_poses) + 2) + 4 * len(bad_cmds)
    assert s["malformed"] == expected
    assert s["malformed_truth"] == 1


def test_processes_started_by_hand_across_hosts(tmp_path):
    """Router, supervisor and robots started through the CLI as on separate hosts (loopback)."""
    endpoint = f"tcp/127.0.0.1:{session.free_port()}"
    cfg = C.load(None, ["swarm.n_robots=3", "run.duration_s=4"])
    conf = tmp_path / "config.toml"
    C.save(cfg, conf)
    log = open(tmp_path / "router.log", "wb")
    procs = [spawn("router", "--listen", endpoint, stdout=log, stderr=log)]
    try:
        wait_for(lambda: b"listening" in (tmp_path / "router.log").read_bytes(), 30, "the router")
        common = ["--run", "byhand", "--connect", endpoint, "--config", str(conf)]
        sup = spawn("supervisor", *common, "--out", str(tmp_path / "run"))
        robots = [spawn("agent", "--id", str(i), *common) for i in range(3)]
        procs += [sup, *robots]
        assert sup.wait(timeout=120) == 0
        assert [r.wait(timeout=30) for r in robots] == [0, 0, 0]  # stopped by the supervisor
        s = json.loads((tmp_path / "run" / "summary.json").read_text())
        assert s["alive"] == [0, 1, 2] and s["delivered"] > 0
    finally:
        runner.stop_all([runner.Child(str(p.pid), p, tmp_path / "router.log") for p in procs], grace=5)


def test_robots_exit_by_themselves_when_the_supervisor_dies(tmp_path):
    endpoint = f"tcp/127.0.0.1:{session.free_port()}"
    cfg = C.load(None, ["swarm.n_robots=2", "run.duration_s=60", "run.watchdog_s=1.5"])
    conf = tmp_path / "config.toml"
    C.save(cfg, conf)
    router = runner.start_router(tmp_path, endpoint)
    common = ["--run", "orphans", "--connect", endpoint, "--config", str(conf)]
    sup = spawn("supervisor", *common, "--out", str(tmp_path / "run"))
    robots = [spawn("agent", "--id", str(i), *common, stderr=subprocess.PIPE) for i in range(2)]
    try:
        wait_for(lambda: (tmp_path / "run" / "metrics.csv").exists()
                 and len((tmp_path / "run" / "metrics.csv").read_text().splitlines()) > 3,
                 60, "the run to start")
        sup.send_signal(signal.SIGKILL)
        sup.wait()
        codes = [r.wait(timeout=20) for r in robots]
        assert codes == [3, 3]
        assert all(b"no word from the supervisor" in r.stderr.read() for r in robots)
    finally:
        runner.stop_all([router, *(runner.Child("p", p, tmp_path) for p in (sup, *robots))])


def test_a_dead_router_fails_the_run_with_a_clear_message(tmp_path):
    router = runner.start_router(tmp_path, f"tcp/127.0.0.1:{session.free_port()}")
    cfg = C.load(None, ["swarm.n_robots=3", "run.duration_s=60", "run.watchdog_s=1.5"])
    out = tmp_path / "emu"
    error = {}

    def go():
        try:
            runner.run(cfg, out, connect=router.endpoint)
        except runner.RunError as exc:
            error["e"] = str(exc)

    thread = threading.Thread(target=go)
    thread.start()
    try:
        wait_for(lambda: (out / "metrics.csv").exists()
                 and len((out / "metrics.csv").read_text().splitlines()) > 3, 60, "the run to start")
        router.proc.kill()
        router.proc.wait()
        thread.join(timeout=60)
        assert not thread.is_alive()
    finally:
        runner.stop_all([router])
    assert "e" in error and ("supervisor" in error["e"] or "robot" in error["e"]), error
    assert "\n" not in error["e"]
    # what was measured is kept, and the summary says the run did not end normally
    s = json.loads((out / "summary.json").read_text())
    assert (s["failed"] or s["interrupted"]) and not s["converged"]
    assert len(read_metrics(out / "metrics.csv")["t"]) > 3


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL], ids=lambda s: s.name)
def test_stopping_the_runner_stops_the_whole_run(tmp_path, sig):
    out = tmp_path / "run"
    proc = subprocess.Popen(swarm_cli("run", "--out", str(out), "--set", "swarm.n_robots=3",
                                      "--set", "run.watchdog_s=2"), stderr=subprocess.PIPE)
    try:
        wait_for(lambda: (out / "metrics.csv").exists()
                 and len((out / "metrics.csv").read_text().splitlines()) > 2, 60, "the run to start")
        family = psutil.Process(proc.pid).children(recursive=True)
        assert len(family) >= 5  # router, supervisor, 3 robots
        proc.send_signal(sig)
        if sig == signal.SIGKILL:
            # no clean-up code runs: the router sees its stdin close, the others their watchdogs
            assert proc.wait(timeout=30) == -signal.SIGKILL
            gone, alive = psutil.wait_procs(family, timeout=20)
        else:
            assert proc.wait(timeout=30) == 130
            assert b"interrupted" in proc.stderr.read()
            gone, alive = psutil.wait_procs(family, timeout=10)
            assert json.loads((out / "summary.json").read_text())["interrupted"]  # nothing lost
        assert not alive
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_the_default_swarm_run(tmp_path):
    # its wall time is measured by benchmarks/bench_emulator.py, not asserted here
    r = subprocess.run(swarm_cli("run", "--out", str(tmp_path / "run")), capture_output=True,
                       text=True, timeout=180)
    assert r.returncode == 0, r.stderr
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert s["converged"] and len(s["alive"]) == 10 and s["H_final"] < s["H_initial"]
    assert (tmp_path / "run" / "trajectories.png").exists() and (tmp_path / "run" / "cost.png").exists()


def test_a_robot_without_a_router_says_so_in_one_line(tmp_path):
    cfg = C.load(None, ["swarm.n_robots=2", "run.connect_timeout_s=1"])
    C.save(cfg, tmp_path / "c.toml")
    nowhere = f"tcp/127.0.0.1:{session.free_port()}"
    for args in (["agent", "--id", "1"], ["supervisor", "--out", str(tmp_path / "run")]):
        r = subprocess.run(swarm_cli(*args, "--run", "x", "--connect", nowhere, "--config",
                                     str(tmp_path / "c.toml")), capture_output=True, text=True, timeout=60)
        assert r.returncode == 1
        line = r.stderr.strip()
        assert "\n" not in line and nowhere in line and ("robot 1" in line or "supervisor" in line)
    r = subprocess.run(swarm_cli("agent", "--id", "7", "--run", "x", "--connect", nowhere, "--config",
                                 str(tmp_path / "c.toml")), capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--id" in r.stderr
