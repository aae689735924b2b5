"""Integration tests: a real local zenoh router, real robot and supervisor processes.

Waits are on events (a router's "listening" line, liveliness tokens, process exits), never on
fixed sleeps. After every test no process started by it may remain.
"""

import math
import os
import signal
import subprocess
import time

import msgpack
import numpy as np
import psutil
import pytest
import zenoh

from swarm_emulator.experiments import config as C
from swarm_emulator.experiments.run import children, runner
from swarm_emulator.experiments.pytest_plugin import SwarmError
from swarm_emulator.experiments.run.sim import simulate
from swarm_emulator.netmodel import session, wire
from swarm_emulator.supervisor.records import read_events, read_metrics, read_summary, read_trajectories
from helpers import (NEAR_GRID3_SCENARIO, NEVER_CONVERGES, binomial_interval, csvrows, matches_simulation,
                     refused_by_reason, run_started, spawn, story, swarm_cli, wait_for, wait_listening)

pytestmark = [pytest.mark.integration, pytest.mark.usefixtures("no_process_left_behind")]

# Statistical checks hold at 99.9 % confidence each (two-sided normal quantile 3.29).
CONFIDENCE, Z = 0.999, 3.29




def emulate(tmp_path, overrides, **kw):
    cfg = C.load(None, overrides)
    out = tmp_path / "emu"
    return cfg, out, runner.run(cfg, out, **kw)


def assert_start_and_end_only(events, summary):
    """The event log of a run in which nothing failed and nobody stopped it: its start and its
    end, nothing else (in particular no robot_lost for the robots the supervisor stops)."""
    events = story(events)
    assert [e["event"] for e in events] == ["run_start", "run_end"], events
    start, end = events
    assert start["t"] == 0.0 and start["robots"] == summary["n_robots"]
    assert end["t"] == pytest.approx(summary["t_end"], abs=1e-6)
    assert (end["converged"], end["interrupted"], end["failed"]) == (summary["converged"], False, None)


def detected_by(events, t, tol=1e-6):
    """How many failure_detected events lie at or before each time in ``t``. Events carry t
    rounded to 1e-6; a detection and the sample that first leaves the robot out share one
    clock reading (both in the same supervisor tick) or the detection comes earlier."""
    times = np.array([e["t"] for e in events if e["event"] == "failure_detected"])
    return (times[None, :] <= np.asarray(t)[:, None] + tol).sum(axis=1)


def forgotten_by(cfg, t_gone):
    """Latest trajectory time at which a survivor may still list a robot that stopped talking
    at ``t_gone``: the robot's last pose left before then; a survivor takes it in at its next
    poll (network.poll_ms, no latency configured) and forgets the robot at its first control
    tick more than network.staleness_s later; its telemetry of that tick is the first without
    it. One supervisor sample period is headroom for the two loopback hops (pose to the
    survivor, telemetry to the supervisor), which the code does not bound."""
    return (t_gone + cfg.network.poll_ms / 1e3 + cfg.network.staleness_s
            + 1 / cfg.control.rate_hz + 1 / cfg.run.metrics_hz)


def assert_on_schedule(t, cfg):
    """metrics.csv's sample times as the supervisor's loop guarantees them: tick 0 at t0 (the
    first row is written before tick 1's slot: only the run_start line comes between t0 and its
    clock reading), then ticks in increasing order, each sampled no earlier than its slot
    k / metrics_hz (a late tick is skipped, never caught up), so t grows strictly and the k-th
    row is at or after slot k. Gaps are not bounded below: a late tick may be followed at once
    by the next one. The first row at or after run.duration_s is the last, so there are fewer
    than duration_s * metrics_hz + 2 rows."""
    period = 1 / cfg.run.metrics_hz
    assert 0 <= t[0] < period
    assert (np.diff(t) > 0).all()
    assert (t >= np.arange(len(t)) * period - 1e-6).all()
    assert (t[:-1] < cfg.run.duration_s).all() and len(t) < cfg.run.duration_s * cfg.run.metrics_hz + 2


def test_voronoi_emulation_matches_the_reference_simulation(tmp_path):
    cfg, out, emu = emulate(tmp_path, NEAR_GRID3_SCENARIO)
    matches_simulation(emu, cfg, tmp_path / "sim")
    assert emu["dropped_loss"] == emu["dropped_range"] == 0
    assert emu["delivered"] > 0 and emu["malformed"] == 0
    assert (emu["lost"], emu["failures"], emu["interrupted"], emu["failed"]) == ([], [], False, None)
    assert_start_and_end_only(read_events(out / "events.jsonl"), emu)
    assert (out / "recording.rrd").read_bytes()[:4] == b"RRF2"  # a rerun recording
    assert_on_schedule(read_metrics(out / "metrics.csv")["t"], cfg)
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
    # Robot i's row (its telemetry of some tick) lists j only if i took in a pose of j at most
    # staleness_s before that tick (it forgets older ones at every tick), at its next poll
    # after j sent it (no latency), and that pose was in range of i's own position then, which
    # dates from i's tick before. So the row's position of i is at most staleness_s plus a
    # control period later than the one tested, and the row's position of j (from j's latest
    # tick) at most staleness_s plus a control period and a poll. Each moved at max_speed at
    # most; one supervisor sample period is headroom for the loopback hops (pose, telemetry),
    # which the code does not bound.
    poll, period = cfg.network.poll_ms / 1e3, 1 / cfg.control.rate_hz
    slack = speed * (2 * stale + 2 * period + poll + 1 / cfg.run.metrics_hz)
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
    # rows from the first staleness_s may predate a pose: the checks below skip them
    settled = [r for r in rows if float(r["t"]) >= stale + period]
    # and out-of-range robots were really out of the neighbour sets: someone had fewer than all
    assert min(len(r["neighbors"].split()) for r in settled) < cfg.swarm.n_robots - 1
    # Robots clearly in range were neighbours: the spatially partitioned keys hid none of their
    # poses (same slack, the other way round); a robot that lists no one is checked too
    n, checked = cfg.swarm.n_robots, 0
    for r in settled:
        i = int(r["id"])
        for j in set(range(n)) - {i} - set(map(int, r["neighbors"].split())):
            if (r["t"], j) in at:
                assert np.linalg.norm(at[(r["t"], i)] - at[(r["t"], j)]) > radius - slack, (r, j)
                checked += 1
    assert checked > 0
    # and zenoh carried fewer poses than a subscription to every robot would have
    assert s["received"] < 0.9 * s["sent"] * (n - 1)


def test_k_nearest_neighbours_with_bursty_loss(tmp_path):
    k, stale = 2, 0.5
    # On a line at y = 0.5 the two nearest of every robot are clear: its second and third
    # nearest are at least 0.1 farther apart than each other, and with every robot moving at
    # most max_speed * duration_s = 0.02, a distance changes by at most 0.04, so no two can
    # change order. Every robot's 2 nearest are the same all run long.
    xs = [0.05, 0.15, 0.40, 0.95]
    loss, burst = 0.3, 4.0
    cfg, out, s = emulate(tmp_path, [
        'network.topology="knn"', f"network.k={k}", f"network.staleness_s={stale}",
        'network.loss_model="gilbert_elliott"', f"network.loss={loss}", f"network.burst_length={burst}",
        "swarm.n_robots=4", f"swarm.initial={[[x, 0.5] for x in xs]}", "control.max_speed=0.005",
        "run.duration_s=4"])
    assert s["alive"] == [0, 1, 2, 3]
    rows = csvrows(out / "trajectories.csv")
    at = {(r["t"], int(r["id"])): np.array([float(r["x"]), float(r["y"])]) for r in rows}
    # A robot admits a pose only if its sender is among the k nearest of the positions it has
    # received. Until it has heard everyone (within a control period of the start, all robots
    # sending from before it) it may admit a farther one, which it then forgets at its first
    # tick staleness_s later (+ one sample period of headroom for the telemetry's hop). Later,
    # a burst of losses longer than staleness_s makes it forget a nearer robot (it ranks only
    # what it received), and it may then admit a farther one, kept for staleness_s: so a
    # farther robot is used only within that long after a row where a nearest one was missing.
    settled = stale + 2 / cfg.control.rate_hz + 1 / cfg.run.metrics_hz
    checked = {i: 0 for i in range(4)}
    missing_at: dict[int, list[float]] = {i: [] for i in range(4)}
    for r in rows:
        i, t = int(r["id"]), float(r["t"])
        d = {j: np.linalg.norm(at[(r["t"], j)] - at[(r["t"], i)]) for j in range(4) if j != i}
        nearest = set(sorted(d, key=d.get)[:k])
        used = {int(j) for j in r["neighbors"].split()}
        if not nearest <= used:
            missing_at[i].append(t)
        if t <= settled:
            continue
        assert used <= nearest or any(t - settled <= m <= t for m in missing_at[i]), (r, nearest)
        checked[i] += used == nearest
    assert all(checked.values()), checked  # every robot did use its k nearest
    # the others were refused by the topology (after the channel: knn ranks what was received)
    assert s["dropped_range"] > 0
    # Gilbert-Elliott: each link's losses are a two-state Markov chain started stationary, so the
    # mean loss is exactly `loss`; its count over n decisions has variance at most
    # n p (1 - p) (1 + lam) / (1 - lam), lam = 1 - q - r the chain's eigenvalue (see
    # test_netmodel), here 4.6 times the Bernoulli variance. Under knn every pose received
    # meets the channel first, so all of them are loss decisions.
    decided = s["received"]
    r_ = 1 / burst
    q_ = loss * r_ / (1 - loss)
    lam = 1 - q_ - r_
    sigma = math.sqrt(decided * loss * (1 - loss) * (1 + lam) / (1 - lam))
    assert s["dropped_loss"] > 0
    assert abs(s["dropped_loss"] - loss * decided) <= Z * sigma, (s["dropped_loss"], decided)


def test_a_graph_topology_without_reordering(swarm, zenoh_router):
    """A path graph 0 - 1 - 2 with a jitter large enough to reorder, and network.reorder = false.
    The reordered count is not in the summary or the run directory: it is read here from the
    robots' telemetry (their counters), which this test subscribes to on the run's router."""
    # poses 100 ms apart with delays N(100 ms, (50 ms)^2): consecutive ones would swap with
    # probability P(N(0, 2 * 50^2) > 100) = 8 % if reordering were allowed (measured with
    # network.reorder = true: 6 of 134 deliveries came out of order)
    cfg = C.load(None, ['network.topology="graph"', "network.edges=[[0, 1], [1, 2]]",
                        "network.reorder=false", "network.latency_ms=100", "network.jitter_ms=50",
                        "swarm.n_robots=3", "run.duration_s=3"])
    latest: dict[int, wire.Truth] = {}

    def keep(sample):  # the newest telemetry with counters (they ride along once a second)
        m = wire.decode_truth(sample.payload.to_bytes(), cfg.swarm.n_robots)
        if m is not None and m.counters and (m.id not in latest or m.seq > latest[m.id].seq):
            latest[m.id] = m

    with zenoh.open(session.config("client", connect=[zenoh_router])) as z:
        # subscribed as the run starts (its robots are processes yet to start): the counters
        # are cumulative, so the newest that came in are those of (nearly) the whole run
        run = swarm(cfg, connect=zenoh_router)
        sub = z.declare_subscriber(session.Keys(run.run_id).truth_all, keep)
        try:
            s = run.result(timeout=120).summary
        finally:
            sub.undeclare()
    assert s["alive"] == [0, 1, 2] and s["delivered"] > 0
    graph = {0: {1}, 1: {0, 2}, 2: {1}}
    rows = csvrows(run.run_dir / "trajectories.csv")
    for r in rows:
        assert {int(j) for j in r["neighbors"].split()} <= graph[int(r["id"])], r
    assert any(r["neighbors"].split() == ["0", "2"] for r in rows if r["id"] == "1")
    assert s["dropped_range"] > 0  # 0 and 2 hear each other but are not neighbours
    assert sorted(latest) == [0, 1, 2]
    for i, m in latest.items():
        assert m.counters["delivered"] > 0 and m.counters["reordered"] == 0, (i, m.counters)


def test_measured_loss_and_delay_match_the_configuration(tmp_path):
    loss, latency, jitter = 0.3, 50.0, 10.0
    cfg, out, s = emulate(tmp_path, [f"network.loss={loss}", f"network.latency_ms={latency}",
                                     f"network.jitter_ms={jitter}", "run.duration_s=8",
                                     "swarm.n_robots=6"])
    # Every pose a robot heard was decided once: in range here (no range set), then lost or
    # queued for delivery; those still queued at the end are neither lost nor delivered.
    assert s["dropped_range"] == 0
    decided = s["received"] - s["dropped_range"]
    queued = decided - s["dropped_loss"] - s["delivered"]
    assert decided > 0 and queued >= 0
    # each decision is an independent Bernoulli(loss) draw (one stream per link), so the count
    # lost is Binomial(decided, loss), however many were decided
    lo, hi = binomial_interval(decided, loss, CONFIDENCE)
    assert lo <= s["dropped_loss"] <= hi, (s["dropped_loss"], decided, lo, hi)
    # The receiver measures now - sent_at when it releases a pose, at its first poll at or
    # after sent_at + the drawn delay, so each measured delay is at least its drawn delay,
    # N(latency, jitter^2) (truncated at 0, which is 5 sigma away here). The mean of n draws is
    # above latency - Z jitter / sqrt(n) at our confidence: 0.8 ms below the latency here.
    # The few poses still queued at the end, drawn longest, are left out of the measured mean:
    # measured fewer than 1 % of those delivered, a few jitters above the mean, they lower it
    # by ~0.2 ms, within that bound. What comes on top of the draw, transport and the wait for
    # the next poll (up to network.poll_ms while the robot keeps its schedule; measured mean
    # 2.6 ms above the latency), is not bounded by the code, so no upper bound is asserted;
    # test_netmodel checks the poll part on a simulated clock.
    n = s["delivered"]
    assert s["delay_mean_ms"] >= latency - Z * jitter / math.sqrt(n)
    # the added waits do not depend on the draw, so they only add variance: the spread is at
    # least the jitter's, less the standard error of a standard deviation, sigma / sqrt(2 n)
    assert s["delay_std_ms"] >= jitter * (1 - Z / math.sqrt(2 * n))
    # the percentiles come from every robot's delay histogram, summed: the median of the draw
    # is the latency (a symmetric jitter), and the waits only add, so the measured median is
    # at least the latency less its standard error (1.25 sigma / sqrt(n)) and half a bin
    assert s["delay_p50_ms"] >= latency - Z * 1.25 * jitter / math.sqrt(n) - 0.05
    # (Cantelli: less than 1 % of any distribution lies 10 standard deviations above its mean)
    assert s["delay_p50_ms"] < s["delay_p99_ms"] <= s["delay_mean_ms"] + 10 * s["delay_std_ms"]
    m = read_metrics(out / "metrics.csv")
    assert m["delay_p99_ms"][-1] == pytest.approx(s["delay_p99_ms"], abs=1.0)


def test_crashing_three_of_ten_robots(tmp_path):
    cfg, out, s = emulate(tmp_path, ['control.law="voronoi"', "control.gain=20",
                                     'failures=[{at_s = 3.0, robots = [2, 5, 7], mode = "crash"}]',
                                     "run.duration_s=30"])
    assert s["alive"] == [0, 1, 3, 4, 6, 8, 9] and len(s["final_positions"]) == 7
    assert s["undetected"] == [] and s["lost"] == []
    events = story(read_events(out / "events.jsonl"))
    # injected together at the first tick at or after at_s, then each detected by its token
    assert [e["event"] for e in events] == ["run_start", *["failure_injected"] * 3,
                                            *["failure_detected"] * 3, "run_end"]
    injected = {e["robot"]: e["t"] for e in events if e["event"] == "failure_injected"}
    detected = {e["robot"]: e for e in events if e["event"] == "failure_detected"}
    assert list(injected) == [2, 5, 7] and set(detected) == {2, 5, 7}
    assert len(set(injected.values())) == 1 and injected[2] >= 3.0
    for r, e in detected.items():
        assert (e["mode"], e["by"]) == ("crash", "liveliness")
        assert e["t"] >= injected[r] and e["latency_s"] == pytest.approx(e["t"] - injected[r], abs=2e-6)
    # ten alive until each detection, then one fewer for each
    m = read_metrics(out / "metrics.csv")
    assert (m["n_alive"] == 10 - detected_by(events, m["t"])).all()
    # the survivors re-cover: H of the seven falls again from the first sample without the three ...
    first7 = int(np.flatnonzero(m["n_alive"] == 7)[0])
    assert s["H_final"] < m["H_alpha"][first7]
    assert s["converged"]
    # Survivors learn of a crash only by no longer hearing from the robot: each crashed robot
    # is listed by a survivor before the crash and by nobody after forgotten_by(...)
    rows = csvrows(out / "trajectories.csv")
    last_listed = {}
    for j, e in detected.items():
        listing = [float(r["t"]) for r in rows if str(j) in r["neighbors"].split()]
        assert min(listing) < injected[j]
        assert max(listing) <= forgotten_by(cfg, e["t"]), (j, e["t"], max(listing))
        last_listed[j] = max(listing)
    # ... and then re-cover as seven: from the first sample at which no survivor knows of the
    # three any more, the reference simulator takes seven robots where the emulated ones go.
    # Both descend H_V of the same seven from the same start, the emulated robots on poses a
    # few ms old at wall-clock ticks: measured up to 2e-5 relative apart; 1e-3 is 50 times that.
    traj = read_trajectories(out / "trajectories.csv")
    t_forgot = min(t for t in traj[0][:, 0] if t > max(last_listed.values()))
    start = [traj[i][traj[i][:, 0] >= t_forgot][0, 1:].tolist() for i in s["alive"]]
    ref_cfg = C.load(None, ['control.law="voronoi"', "control.gain=20", "swarm.n_robots=7",
                            f"swarm.initial={start}"])
    (tmp_path / "sim").mkdir()
    ref = simulate(ref_cfg, tmp_path / "sim")
    assert s["H_final"] == pytest.approx(ref["H_final"], rel=1e-3)


def test_freeze_silent_and_stop_are_detected(tmp_path):
    failures = ('failures=[{at_s = 2.0, robots = [1], mode = "freeze"}, '
                '{at_s = 2.0, robots = [2], mode = "silent"}, {at_s = 2.0, robots = [3], mode = "stop"}]')
    cfg, out, s = emulate(tmp_path, [failures, "swarm.n_robots=5", "run.duration_s=6"])
    by = {f["robot"]: (f["mode"], f["by"]) for f in s["failures"]}
    assert by == {1: ("freeze", "telemetry"), 2: ("silent", "telemetry"), 3: ("stop", "liveliness")}
    assert s["alive"] == [0, 1, 2, 4] and s["lost"] == []
    detected = {f["robot"]: f["detected_at"] for f in s["failures"]}
    traj = read_trajectories(out / "trajectories.csv")
    # robot 1 reported "frozen" only once it had stopped moving: from the sample that took in
    # that report on (detection and sample share the tick's clock reading, or the detection
    # comes first) its position never changed again
    frozen = traj[1][traj[1][:, 0] >= detected[1] - 1e-6]
    assert len(frozen) > 1 and np.ptp(frozen[:, 1:], axis=0).max() == 0.0
    # the silent robot sent its last pose before its report of "silent": it is forgotten; the
    # frozen robot keeps talking and is still heard
    late = [r for r in csvrows(out / "trajectories.csv") if float(r["t"]) > forgotten_by(cfg, detected[2])]
    others_seen = {int(j) for r in late for j in r["neighbors"].split()}
    assert late and 2 not in others_seen and 1 in others_seen


def test_malformed_messages_are_counted_and_dropped(swarm):
    run = swarm(C.load(None, ["swarm.n_robots=4", "run.duration_s=6"]))
    keys = session.Keys(run.run_id)
    with zenoh.open(session.config("client", connect=[run.endpoint])) as z:
        wait_listening(z, keys, 4)
        good = wire.encode_pose(1, 10**6, time.time(), (0.5, 0.5))
        bad_poses = [b"", b"\xff\x00garbage", msgpack.packb([1, 2, 3]),
                     msgpack.packb({"v": wire.SCHEMA + 1, "id": 1, "seq": 1, "t": time.time(), "p": [0.5, 0.5]}),
                     msgpack.packb({"v": wire.SCHEMA, "id": 1, "seq": 1, "t": time.time(), "p": [math.nan, 0.5]}),
                     msgpack.packb({"v": wire.SCHEMA, "id": True, "seq": 1, "t": time.time(), "p": [0.5, 0.5]}),
                     b"x" * 20000,  # more than a pose and the largest message a law may send
                     msgpack.packb({"v": wire.SCHEMA, "id": 1, "seq": 1, "t": time.time(), "p": [1.5, 0.5]})]
        for payload in bad_poses:
            z.put(keys.pose(1), payload)
        z.put(keys.pose(3), good)  # a valid pose on another robot's key: foreign
        z.put(keys.pose(99), wire.encode_pose(99, 1, time.time(), (0.5, 0.5)))
        bad_cmds = [b"\x00", msgpack.packb({"v": wire.SCHEMA + 1, "cmd": "crash", "t": time.time()}),
                    msgpack.packb({"v": wire.SCHEMA, "cmd": "explode", "t": time.time()}),
                    msgpack.packb({"v": wire.SCHEMA, "cmd": "crash", "t": math.nan})]
        for payload in bad_cmds:
            z.put(keys.cmd_all, payload)
        z.put(keys.truth(0), b"\x93nonsense")
    s = run.result(timeout=120).summary
    assert s["alive"] == [0, 1, 2, 3]  # nobody died
    # each of the 4 robots heard every bad pose (the 7, the foreign-key one, id 99) and command
    expected = 4 * (len(bad_poses) + 2) + 4 * len(bad_cmds)
    assert s["malformed"] == expected
    assert s["malformed_truth"] == 1
    by_reason = refused_by_reason(s)
    assert by_reason == {"pose": {"malformed": 4 * 5, "version": 4, "oversize": 4, "outside_q": 4,
                                  "key_mismatch": 4, "foreign_id": 4},
                         "cmd": {"malformed": 4 * 3, "version": 4}, "truth": {"malformed": 1}}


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
        s = read_summary(tmp_path / "run")
        assert s["alive"] == [0, 1, 2] and s["delivered"] > 0 and s["lost"] == []
        assert_start_and_end_only(read_events(tmp_path / "run" / "events.jsonl"), s)
        assert_on_schedule(read_metrics(tmp_path / "run" / "metrics.csv")["t"], cfg)
    finally:
        children.stop_all([children.Child(str(p.pid), p, tmp_path / "router.log") for p in procs], grace=5)


def test_a_robot_that_dies_unasked_is_recorded_as_lost(tmp_path, zenoh_router):
    """Started by hand, so no runner fails the run: the supervisor carries on without it."""
    cfg = C.load(None, ["swarm.n_robots=3", "run.duration_s=4", NEVER_CONVERGES])
    conf = tmp_path / "config.toml"
    C.save(cfg, conf)
    common = ["--run", "lost", "--connect", zenoh_router, "--config", str(conf)]
    run = tmp_path / "run"
    sup = spawn("supervisor", *common, "--out", str(run))
    robots = [spawn("agent", "--id", str(i), *common) for i in range(3)]
    try:
        wait_for(run_started(run), 60, "the run to start")
        robots[1].send_signal(signal.SIGKILL)
        assert sup.wait(timeout=60) == 0  # two robots are left: the run goes on to its end
        assert [r.wait(timeout=30) for r in robots] == [0, -signal.SIGKILL, 0]
    finally:
        children.stop_all([children.Child("p", p, tmp_path) for p in (sup, *robots)])
    s = read_summary(run)
    assert (s["lost"], s["alive"], s["failures"], s["undetected"]) == ([1], [0, 2], [], [])
    assert (s["failed"], s["interrupted"]) == (None, False)
    events = story(read_events(run / "events.jsonl"))
    assert [e["event"] for e in events] == ["run_start", "robot_lost", "run_end"]
    lost = events[1]
    assert (lost["robot"], lost["by"]) == (1, "liveliness")
    m = read_metrics(run / "metrics.csv")
    assert (m["n_alive"] == np.where(m["t"] >= lost["t"] - 1e-6, 2, 3)).all()


def test_a_robot_that_dies_unasked_fails_the_run_and_is_named(swarm):
    run = swarm(C.load(None, ["swarm.n_robots=3", "run.duration_s=60", NEVER_CONVERGES]))
    run.wait_samples(3, timeout=60)
    victim = run.pids()["robot 1"]
    os.kill(victim, signal.SIGKILL)
    with pytest.raises(SwarmError) as failed:
        run.result(timeout=60)
    error = str(failed.value)  # "the run failed: " and the runner's reason
    assert error.startswith(f"the run failed: robot 1 (pid {victim}) exited unexpectedly with status "
                            f"{-signal.SIGKILL}: "), error
    assert "\n" not in error


def test_robots_exit_by_themselves_when_the_supervisor_dies(tmp_path, zenoh_router):
    cfg = C.load(None, ["swarm.n_robots=2", "run.duration_s=60", "run.watchdog_s=1.5", NEVER_CONVERGES])
    conf = tmp_path / "config.toml"
    C.save(cfg, conf)
    common = ["--run", "orphans", "--connect", zenoh_router, "--config", str(conf)]
    sup = spawn("supervisor", *common, "--out", str(tmp_path / "run"))
    robots = [spawn("agent", "--id", str(i), *common, stderr=subprocess.PIPE) for i in range(2)]
    try:
        wait_for(run_started(tmp_path / "run"), 60, "the run to start")
        sup.send_signal(signal.SIGKILL)
        sup.wait()
        codes = [r.wait(timeout=20) for r in robots]
        assert codes == [3, 3]
        assert all(b"no word from the supervisor" in r.stderr.read() for r in robots)
    finally:
        children.stop_all([children.Child("p", p, tmp_path) for p in (sup, *robots)])


def test_a_dead_router_fails_the_run_with_a_clear_message(swarm):
    run = swarm(C.load(None, ["swarm.n_robots=3", "run.duration_s=60", "run.watchdog_s=1.5", NEVER_CONVERGES]))
    out = run.run_dir
    run.wait_samples(3, timeout=60)
    os.kill(run.pids()["router"], signal.SIGKILL)  # the router the handle started for the run
    with pytest.raises(SwarmError) as failed:
        run.result(timeout=60)
    # Zenoh drops every robot's token at the supervisor as soon as its router is gone: an outage,
    # not three deaths. The supervisor waits run.watchdog_s for the router (as long as the
    # robots' watchdogs wait for it), then gives up naming the router; the runner reports the
    # supervisor's reason, not the robots that exited by their watchdogs meanwhile
    gone = f"lost the router at {run.endpoint} and it was not back within run.watchdog_s = 1.5 s"
    assert str(failed.value) == f"the run failed: supervisor exited with status 1: supervisor: {gone}"
    # what was measured is kept, and the summary says why the run failed
    s = read_summary(out)
    assert (s["failed"], s["interrupted"], s["converged"], s["lost"]) == (gone, False, False, [])
    events = story(read_events(out / "events.jsonl"))
    assert [e["event"] for e in events] == ["run_start", "outage_start", "run_end"]
    t = read_metrics(out / "metrics.csv")["t"]  # the rows before the outage; none during it
    assert len(t) >= 3 and (t <= events[1]["t"] + 1e-6).all()
    assert events[1]["robots"] == [0, 1, 2] and events[-1]["failed"] == gone


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL], ids=lambda s: s.name)
def test_stopping_the_runner_stops_the_whole_run(tmp_path, sig):
    out = tmp_path / "run"
    # SIGINT reaches a runner that started with it ignored, as a background job of a
    # non-interactive shell does (CI scripts): Ctrl-C must work all the same
    ignore = (lambda: signal.signal(signal.SIGINT, signal.SIG_IGN)) if sig == signal.SIGINT else None
    proc = subprocess.Popen(swarm_cli("run", "--out", str(out), "--set", "swarm.n_robots=3",
                                      "--set", "run.watchdog_s=2", "--set", NEVER_CONVERGES),
                            stderr=subprocess.PIPE, preexec_fn=ignore)
    try:
        wait_for(run_started(out, rows=1), 60, "the run to start")
        family = psutil.Process(proc.pid).children(recursive=True)
        assert len(family) == 6  # router, supervisor, fork server, 3 robots (its children)
        proc.send_signal(sig)
        if sig == signal.SIGKILL:
            # no clean-up code runs: the router and the fork server see their stdin close
            # (the server ends its robots), the supervisor loses its router
            assert proc.wait(timeout=30) == -signal.SIGKILL
            gone, alive = psutil.wait_procs(family, timeout=20)
        else:
            assert proc.wait(timeout=30) == 130
            assert b"interrupted" in proc.stderr.read()
            gone, alive = psutil.wait_procs(family, timeout=10)
            # what was measured is kept; the run was stopped, nothing failed and no robot was
            # lost (the robots went because the runner stopped them, with the supervisor)
            s = read_summary(out)
            assert (s["interrupted"], s["failed"], s["converged"], s["lost"]) == (True, None, False, [])
            events = story(read_events(out / "events.jsonl"))
            assert [e["event"] for e in events] == ["run_start", "run_end"], events
            assert (events[1]["interrupted"], events[1]["failed"]) == (True, None)
        assert not alive
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_the_default_swarm_run(tmp_path):
    # The README's main command, cut to its first 10 s: the full 40-s convergence next to
    # swarm sim's is benchmarks/emulator.py's "ideal" row (docs/benchmarks.md), as is its wall time
    short = ["--set", "run.duration_s=10"]
    r = subprocess.run(swarm_cli("run", *short, "--out", str(tmp_path / "run")), capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    s = read_summary(tmp_path / "run")
    assert len(s["alive"]) == 10 and s["H_final"] < s["H_initial"] and "fidelity: ok" in r.stdout
    # from the runner's launch to t0 (router, 11 processes, every token), within run.startup_timeout_s
    assert 0 < s["startup_s"] < 60 and f"start-up {s['startup_s']:.1f} s" in r.stdout
    assert (tmp_path / "run" / "trajectories.png").exists() and (tmp_path / "run" / "cost.png").exists()
    assert_start_and_end_only(read_events(tmp_path / "run" / "events.jsonl"), s)
    # The README's claim: the emulated swarm moves like the reference simulator (the CLI's swarm
    # sim is test_sim's; here in this process)
    (tmp_path / "sim").mkdir()
    ref = simulate(C.load(None, ["run.duration_s=10"]), tmp_path / "sim")
    assert s["H_initial"] == ref["H_initial"]  # one seed, one start, one cost function
    # Mid-descent, the emulated robots trail their twins by their first ticks' phase (measured
    # 1.0e-3 relative in H at 10 s, where H falls 0.5 % a second) and act on poses a few ms old:
    # 5e-3 is a second's descent
    assert s["H_final"] == pytest.approx(ref["H_final"], rel=5e-3)
    # measured 0.008: 0.02 is a fifteenth of the spacing of ten robots on Q (~0.3), so no two
    # robots may swap places
    a = np.array([s["final_positions"][str(i)] for i in range(10)])
    b = np.array([ref["final_positions"][str(i)] for i in range(10)])
    assert np.linalg.norm(a - b, axis=1).max() < 0.02


def test_a_robot_without_a_router_says_so_in_one_line(tmp_path):
    cfg = C.load(None, ["swarm.n_robots=2", "run.connect_timeout_s=1"])
    C.save(cfg, tmp_path / "c.toml")
    nowhere = f"tcp/127.0.0.1:{session.free_port()}"
    for args, who in ((["agent", "--id", "1"], "robot 1"),
                      (["supervisor", "--out", str(tmp_path / "run")], "supervisor")):
        r = subprocess.run(swarm_cli(*args, "--run", "x", "--connect", nowhere, "--config",
                                     str(tmp_path / "c.toml")), capture_output=True, text=True, timeout=60)
        assert r.returncode == 1
        line = r.stderr.strip()
        assert "\n" not in line and line.startswith(f"{who}: cannot reach a router at {nowhere} within 1 s")
    r = subprocess.run(swarm_cli("agent", "--id", "7", "--run", "x", "--connect", nowhere, "--config",
                                 str(tmp_path / "c.toml")), capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--id" in r.stderr
