"""Runs whose robots take their neighbours' poses from relays (``swarm run --relay``)."""

import math
import os
import signal
import subprocess
import threading
import time

import msgpack
import numpy as np
import pytest
import zenoh
from hypothesis import given, settings
from hypothesis import strategies as st

from swarm_emulator.experiments import config as C
from swarm_emulator.experiments.run import children
from swarm_emulator.experiments.pytest_plugin import SwarmError
from swarm_emulator.netmodel import session, wire
from helpers import NEVER_CONVERGES, refused_by_reason, swarm_cli, wait_for

pytestmark = [pytest.mark.integration, pytest.mark.usefixtures("no_process_left_behind")]


def test_a_relay_that_dies_fails_the_run_and_is_named(swarm):
    run = swarm(C.load(None, ["swarm.n_robots=3", "run.duration_s=60", NEVER_CONVERGES]), relay=True)
    run.wait_samples(3, timeout=60)
    pid = run.pids()["relay 0"]
    os.kill(pid, signal.SIGKILL)
    with pytest.raises(SwarmError) as failed:
        run.result(timeout=60)
    assert str(failed.value).startswith(
        f"the run failed: relay 0 (pid {pid}) exited unexpectedly with status {-signal.SIGKILL}")


def test_a_relay_without_a_supervisor_exits_by_itself(tmp_path, zenoh_router):
    conf = tmp_path / "config.toml"
    C.save(C.load(None, ["run.startup_timeout_s=1.5"]), conf)
    relay = subprocess.Popen(swarm_cli("relay", "--run", "alone", "--connect", zenoh_router, "--config",
                                       str(conf)), stderr=subprocess.PIPE, start_new_session=True)
    try:
        assert relay.wait(timeout=30) == 3
        assert b"relay 0: no word from the supervisor" in relay.stderr.read()
    finally:
        children.stop_all([children.Child("relay", relay, tmp_path)])


def test_bad_poses_are_refused_once_by_the_relay_and_a_bad_batch_by_every_robot(swarm):
    run = swarm(C.load(None, ["swarm.n_robots=4", "run.duration_s=6"]), relay=True)
    keys = session.Keys(run.run_id)
    with zenoh.open(session.config("client", connect=[run.endpoint])) as z:
        live = z.liveliness().declare_subscriber(f"swarm/{run.run_id}/alive/**",
                                                 zenoh.handlers.FifoChannel(64), history=True)
        up = set()
        wait_for(lambda: up.update(str(x.key_expr) for x in iter(live.try_recv, None))
                 or len(up) == 6, 60, "4 robots, the relay and the supervisor alive")
        live.undeclare()
        reports = z.declare_subscriber(keys.relay_report(0), zenoh.handlers.RingChannel(8))
        bad_poses = [b"\xff\x00garbage", msgpack.packb({"v": wire.SCHEMA + 1, "id": 1, "seq": 1, "t": time.time(),
                                                        "p": [0.5, 0.5]}),
                     msgpack.packb({"v": wire.SCHEMA, "id": 1, "seq": 1, "t": time.time(), "p": [1.5, 0.5]})]
        for payload in bad_poses:
            z.put(keys.pose(1), payload)
        z.put(keys.pose(3), wire.encode_pose(1, 1, time.time(), (0.5, 0.5)))  # on another's key
        for i in range(4):  # what a relay delivers to each robot, refused by the robot
            z.put(keys.relayed(i), b"\x93not a batch")
            z.put(keys.relayed(i), wire.encode_deliveries(time.time(), [1], [10**6], [time.time()],
                                                          [[0.5, math.inf]], [time.time()], (0,) * 6))
        # the relay reports its four refusals, and the supervisor hears that report too
        relayed = {f"refused_pose_{r}": 1 for r in ("malformed", "version", "outside_q", "key_mismatch")}
        last = {}

        def reported() -> bool:
            for x in iter(reports.try_recv, None):
                last.update(wire.parse_relay_report(x.payload.to_bytes()))
            return last == relayed

        wait_for(reported, 30, "the relay's report of its refusals")
        reports.undeclare()
    s = run.result(timeout=120).summary
    assert s["alive"] == [0, 1, 2, 3]
    by_reason = refused_by_reason(s)
    # the relay's refusals once each, the bad messages by the robot each was put to
    assert by_reason["pose"] == {"malformed": 1 + 4 + 4, "version": 1, "outside_q": 1, "key_mismatch": 1}


NETS = {"ideal": {}, "range": {"network.range": 0.4}, "graph": {"network.topology": '"graph"',
                                                                  "network.edges": "[[0, 1], [1, 2], [2, 5]]"},
        "latency": {"network.latency_ms": 40, "network.range": 0.6},
        "lossy": {"network.loss": 0.3, "network.latency_ms": 20, "network.jitter_ms": 15, "network.range": 0.5},
        "knn": {"network.topology": '"knn"', "network.k": 2, "network.latency_ms": 30}}


@pytest.mark.parametrize("name", NETS)
@settings(max_examples=20, deadline=None)
@given(data=st.data())
def test_a_relay_decides_each_robots_links_as_its_own_model_would(name, data):
    # Robots 0, 2, 3, 5 of 6 are served (robot 4 is silent); each lot of poses reaches the
    # relay together and every robot's own Receiver is offered the same poses one by one, at
    # its latest position. At the ticks of each phase slot, the same poses come out, with the
    # same availability, the same counts, and each with the message and heading it came with
    # (unicycles: a heading a pose, here drawn for some lots and not others).
    from swarm_emulator.netmodel.link import Receiver
    from swarm_emulator.netmodel.relay import Decider

    n, slots, serves = 6, 2, [0, 2, 3, 5]
    cfg = C.load(None, [f"swarm.n_robots={n}", *(f"{k}={v}" for k, v in NETS[name].items())])
    seed = data.draw(st.integers(0, 10**6))
    decider = Decider(serves, n, seed, cfg.network, slots)
    own = {r: Receiver(r, n, seed, cfg.network) for r in serves}
    latest: dict[int, np.ndarray] = {}
    seq = dict.fromkeys(range(n), 0)
    told = {}  # (sender, seq) -> the message its pose came with
    faced = {}  # (sender, seq) -> the heading its pose came with (NaN: none)
    t = 100.0
    for _ in range(data.draw(st.integers(1, 8))):
        t += data.draw(st.floats(0.001, 0.06))
        ids = np.array(data.draw(st.lists(st.sampled_from([0, 1, 2, 3, 5]), min_size=1, unique=True)))
        for i in ids.tolist():
            seq[i] += 1
        seqs = np.array([seq[i] for i in ids.tolist()])
        # sent up to 0.9 ms before reaching the relay, less than the step: each robot's in order
        sent = t - np.array(data.draw(st.lists(st.floats(0, 0.0009), min_size=len(ids), max_size=len(ids))))
        xy = np.array(data.draw(st.lists(st.tuples(st.floats(0, 1), st.floats(0, 1)), min_size=len(ids),
                                         max_size=len(ids)))).reshape(-1, 2)
        said = data.draw(st.lists(st.booleans(), min_size=len(ids), max_size=len(ids)))
        messages = np.empty(len(ids), dtype=object)
        for k, (i, q, says) in enumerate(zip(ids.tolist(), seqs.tolist(), said)):
            messages[k] = told[i, q] = f"{i}:{q}".encode() if says else None
        headings = None
        if data.draw(st.booleans()):
            headings = np.array(data.draw(st.lists(st.floats(-math.pi, math.pi), min_size=len(ids), max_size=len(ids))))
        for k, (i, q) in enumerate(zip(ids.tolist(), seqs.tolist())):
            faced[i, q] = math.nan if headings is None else headings[k]
        decider.hear(ids, seqs, sent, xy, np.full(len(ids), t), messages, headings)
        latest.update(zip(ids.tolist(), xy))
        for r, rx in own.items():
            if r in latest:  # served from its first pose on
                for j in range(len(ids)):
                    rx.offer(int(ids[j]), int(seqs[j]), float(sent[j]), tuple(xy[j]), tuple(latest[r]), t)
        by = t + data.draw(st.floats(0, 0.05))
        for slot in range(slots):
            got = {r: (b, avail, counts, msgs, heads) for r, b, avail, counts, msgs, heads in decider.due(slot, by)}
            assert sorted(got) == [r for r in serves if r % slots == slot and r in latest]
            for r, (b, avail, counts, msgs, heads) in got.items():
                assert list(msgs) == [told[i, q] for i, q in zip(b.ids.tolist(), b.seqs.tolist())]
                np.testing.assert_array_equal(heads, [faced[i, q] for i, q in zip(b.ids.tolist(), b.seqs.tolist())])
                want = sorted((d.sender, d.seq, d.sent_at, d.position, max(d.release_time, d.offered_at))
                              for d in own[r].release(by, tuple(latest[r])))
                assert sorted(zip(b.ids.tolist(), b.seqs.tolist(), b.t.tolist(), map(tuple, b.p.tolist()),
                                  avail.tolist())) == want
                assert counts == own[r].link_counts()


def test_a_relay_puts_each_robot_of_a_slot_its_deliveries_once_a_tick():
    # two poses of robot 1 in one lot (a starved relay) are offered in turn; a bad pose and
    # one from an impossible clock are counted; robot 2 belongs to the other relay of two, robot 3 has not been heard yet; a
    # pose that reached the relay after the previous tick's message counts as available
    # only after that tick
    from swarm_emulator.netmodel.relay import Decider, Relay

    keys, put = session.Keys("t"), []
    cfg = C.load(None, ["swarm.n_robots=6"])
    relay = Relay(Decider([1, 3, 5], 6, 0, cfg.network, slots=2), keys, None, 1, 0.1, threading.Event())
    for at, pose in ((9.9, wire.Pose(1, 4, 9.9, (0.1, 0.1))), (9.95, wire.Pose(5, 4, 9.95, (0.5, 0.5))),
                     (10.0, wire.Pose(1, 5, 10.0, (0.2, 0.2))), (10.0, wire.Pose(2, 5, 10.0, (0.3, 0.3)))):
        relay.inbox.append((at, wire.encode_pose(pose.id, pose.seq, pose.t, pose.p), keys.pose(pose.id)))
    relay.inbox.append((10.0, b"\x00", keys.pose(1)))
    relay.inbox.append((10.0, wire.encode_pose(5, 9, 1e9, (0.5, 0.5)), keys.pose(5)))  # a clock 31 years off

    class Publisher:
        def __init__(self, key, **qos):
            self.key = key
            assert qos == session.DELIVERY_QOS

        def put(self, payload):
            put.append((self.key, wire.parse_deliveries(payload, 6)[0]))

    class Session:
        declare_publisher = Publisher

    relay.z = Session()
    relay.take_in()
    assert relay.counts == {"refused_pose_malformed": 1, "refused_pose_clock_gap": 1} and relay.inbox == []
    relay.put_due(1, 10.05)
    assert [key for key, _ in put] == [keys.relayed(1), keys.relayed(5)]
    to_1, to_5 = put[0][1], put[1][1]
    assert (to_1.tick, to_1.poses.ids.tolist(), to_1.poses.seqs.tolist()) == (10.05, [5, 2], [4, 5])
    assert to_5.poses.ids.tolist() == [1, 2, 1] and to_5.poses.seqs.tolist() == [4, 5, 5]  # offered in turn
    assert to_5.available.tolist() == [np.nextafter(10.05 - 0.1, 10), 10.0, 10.0]
    assert to_1.counts == (2, 0, 0, 0, 0, 2) and to_5.counts == (3, 0, 0, 0, 0, 3)




def test_a_robot_whose_tick_runs_late_leaves_the_next_ticks_message_for_that_tick():
    # robot 0's tick due at 10.0 runs at 10.06: the first message for its tick at 10.1 (put at
    # 10.05) is already there, with a pose due only at 10.09; it waits for the tick at 10.1
    from swarm_emulator.agent.logic import RobotLogic
    from swarm_emulator.agent.robot import Robot

    logic = RobotLogic(C.load(None, ["swarm.n_robots=3"]), 0, 0.0)
    robot = Robot(logic, session.Keys("t"), None, threading.Event(), relay=True)
    for tick, sender, available in ((10.0, 1, 9.98), (10.1, 2, 10.09)):
        robot.batches.append((tick - 0.05, wire.encode_deliveries(
            tick, [sender], [1], [available - 0.01], [[0.5, 0.5]], [available], (1, 0, 0, 0, 0, 1))))
    robot._receive(10.06)
    assert logic.used() == [1] and len(robot.batches) == 1
    robot._receive(10.1)
    assert logic.used() == [1, 2] and not robot.batches


def test_a_relayed_robot_waits_at_its_deadline_for_its_tick_s_message_and_no_longer():
    # nothing came since its last tick: it waits for the message, and ticks as soon as it is in;
    # one that is already in, or none within the wait, costs no more waiting
    from swarm_emulator.agent.logic import RobotLogic
    from swarm_emulator.agent.robot import Robot

    class Sample:
        payload = zenoh.ZBytes(wire.encode_deliveries(10.0, [1], [1], [9.99], [[0.5, 0.5]], [9.99],
                                                      (1, 0, 0, 0, 0, 1)))

    robot = Robot(RobotLogic(C.load(None, ["swarm.n_robots=3"]), 0, 0.0), session.Keys("t"), None,
                  threading.Event(), relay=True)
    started = time.monotonic()
    robot._await_delivery(0.05)
    assert time.monotonic() - started >= 0.05 and not robot.batches
    threading.Timer(0.02, robot._stamped, [Sample()]).start()
    started = time.monotonic()
    robot._await_delivery(30.0)
    assert time.monotonic() - started < 30.0 and len(robot.batches) == 1
    started = time.monotonic()
    robot._await_delivery(30.0)  # it is in: no wait at all
    assert time.monotonic() - started < 1.0


def test_a_robots_counters_reports_merged_as_the_supervisor_merges_them_are_its_counters():
    # most reports carry only the counters that changed; every COUNTERS_FULL_EVERY-th and the
    # last carry them all; merged as the supervisor merges them, they are the robot's after each
    from swarm_emulator.agent.logic import RobotLogic
    from swarm_emulator.agent.robot import COUNTERS_FULL_EVERY, Robot
    from swarm_emulator.netmodel.link import Merged

    class Publisher:
        def __init__(self, key=None):
            self.sent = []

        def put(self, payload):
            self.sent.append(payload)

    class Session:
        declare_publisher = Publisher

    robot = Robot(RobotLogic(C.load(None, ["swarm.n_robots=3"]), 0, time.time()), session.Keys("t"), Session(),
                  threading.Event(), relay=True)
    robot.truth_pub = Publisher()
    merged, fulls, sizes, rng = Merged(), [], [], np.random.default_rng(1)
    reports = 2 * COUNTERS_FULL_EVERY + 3
    for i in range(reports):
        robot.logic.receiver._count_delays(rng.random(3) * 0.05)  # three new delays: a few bins
        robot._counters_due = -math.inf  # a report with counters each time
        robot._publish(final=i == reports - 1)
        t = wire.parse_truth(robot.truth_pub.sent[-1], 3)
        (merged.__setitem__ if t.counters_full else merged.update)(0, t.counters)
        assert merged.parts[0] == robot.logic.counters()
        fulls.append(t.counters_full)
        sizes.append(len(t.counters))
    assert fulls == [i % COUNTERS_FULL_EVERY == 0 or i == reports - 1 for i in range(reports)]
    assert max(s for s, full in zip(sizes, fulls) if not full) < sizes[-1] / 2


def _robot_of(n: int):
    from swarm_emulator.agent.logic import RobotLogic
    from swarm_emulator.agent.robot import Robot

    logic = RobotLogic(C.load(None, [f"swarm.n_robots={n}"]), 0, 0.0)
    logic.obey({"cmd": "start", "t": 0.0}, 0.0)  # its delays are measured from the start on
    return Robot(logic, session.Keys("t"), None, threading.Event(), relay=True)


_entry = st.tuples(st.integers(-1, 6), st.integers(-1, 4),
                   st.sampled_from([-0.01, -0.3, -100.0, math.nan]),  # sent, from the tick
                   st.sampled_from([0.5, 0.25, 1.5, math.nan]),  # x
                   st.sampled_from([0.001, 0.02, 1e300, math.nan]))  # available, from the sending


@settings(max_examples=300, deadline=None)
@given(first=st.lists(_entry, min_size=1, max_size=8), then=st.lists(_entry, max_size=20),  # none: no neighbour
       late=st.sampled_from([-0.005, 0.0, 0.01]), ahead=st.sampled_from([0.0, 0.0, 1.0]),
       headings=st.booleans())
def test_a_relayed_robot_takes_its_usual_message_in_scalars_as_it_takes_any(first, then, late, ahead, headings):
    # wire.parse_few_deliveries and RobotLogic.take_few_decided, or their fall-back to
    # parse_deliveries and take_decided: the same tables and the same counters
    from unittest import mock

    now = 1000.0

    def message(entries, tick):
        ids, seqs, sent, x, avail = ([e[c] for e in entries] for c in range(5))
        t = [tick + d for d in sent]
        return wire.encode_deliveries(tick, ids, seqs, t, [[v, 0.5] for v in x], [a + d for a, d in zip(t, avail)],
                                      (len(ids), 0, 0, 0, 0, len(ids)),
                                      headings=[0.5] * len(ids) if headings else None)

    robots = _robot_of(6), _robot_of(6)
    for robot, usual in zip(robots, (True, False)):
        with mock.patch.object(wire, "parse_few_deliveries", wire.parse_few_deliveries if usual else lambda *a: None):
            for entries, tick in ((first, now - 0.1), (then, now + ahead)):
                robot.batches.append((tick + late, message(entries, tick)))
                robot._receive_relayed(now)
    a, b = (r.logic for r in robots)
    for name in ("_nb_seq", "_nb_heard", "_nb_sent", "_nb_pos", "_nb_heading"):
        assert np.array_equal(getattr(a, name), getattr(b, name), equal_nan=True), name
    assert a.counters() == b.counters() and len(robots[0].batches) == len(robots[1].batches)


def test_a_robot_measures_its_delays_from_the_start_on():
    # before the start the robots stand still while the others start: what the network did
    # then cannot touch the run, and the fidelity verdict does not count it
    from swarm_emulator.agent.logic import RobotLogic

    now = time.time()
    logic = RobotLogic(C.load(None, ["swarm.n_robots=11"]), 0, now)

    def take(seq: int, numpy_way: bool) -> None:
        payload = wire.encode_deliveries(now, np.arange(1, 4), np.full(3, seq), np.full(3, now - 0.01),
                                         np.full((3, 2), 0.5), np.full(3, now), (3, 0, 0, 0, 0, 0))
        if numpy_way:
            logic.take_decided(wire.parse_deliveries(payload, 11)[0], now, now)
        else:
            assert logic.take_few_decided(wire.parse_few_deliveries(payload, 11), now, now)

    take(0, False)
    take(1, True)
    assert logic.used() == [1, 2, 3] and logic.counters()["delivered"] == 6 and logic.counters()["delay_n"] == 0
    logic.obey({"cmd": "start", "t": now}, now)
    take(2, False)
    take(3, True)
    c = logic.counters()
    assert c["delivered"] == 12 and c["delay_n"] == 6 and c["delay_min"] == c["delay_max"] == pytest.approx(0.01)


def test_a_relayed_robot_s_usual_message_is_taken_in_scalars():
    # the case the test above compares is the usual one: ten news from a relay
    now = 1000.0
    ids = list(range(1, 11))
    payload = wire.encode_deliveries(now, ids, [3] * 10, [now - 0.02] * 10, [[0.1 * i, 0.5] for i in range(10)],
                                     [now - 0.01] * 10, (10, 0, 0, 0, 0, 10))
    few = wire.parse_few_deliveries(payload, 11)
    assert few is not None and few.ids == tuple(ids) and few.xy[:4] == (0.0, 0.5, 0.1, 0.5)
    robot = _robot_of(11)
    assert robot.logic.take_few_decided(few, now, now)
    assert robot.logic.used() == ids and robot.logic.counters()["delay_n"] == 10
    heard = robot.logic._nb_heard.copy()
    assert robot.logic.take_few_decided(few, now + 0.1, now + 0.1)  # no news the second time
    assert np.array_equal(robot.logic._nb_heard, heard) and robot.logic.counters()["delay_n"] == 20
    # a relay that fell behind puts a sender twice: its newest, the later of equals, as numpy's path
    twice = wire.encode_deliveries(now, [1, 2, 1, 1], [5, 4, 6, 6], [now - 0.02] * 4,
                                   [[0.3, 0.5], [0.5, 0.5], [0.25, 0.5], [0.75, 0.5]], [now - 0.01] * 4,
                                   (4, 0, 0, 0, 0, 4))
    assert robot.logic.take_few_decided(wire.parse_few_deliveries(twice, 11), now, now)
    assert robot.logic._nb_seq[1:3].tolist() == [6, 4] and robot.logic._nb_pos[1].tolist() == [0.75, 0.5]
    # no neighbour: a message of no pose, which carries the relay's counts
    none = wire.parse_few_deliveries(wire.encode_deliveries(now, [], [], [], np.zeros((0, 2)), [], (14, 0, 0, 0, 0, 14)), 11)
    assert none is not None and none.ids == () and robot.logic.take_few_decided(none, now, now)
    assert robot.logic.counters()["delay_n"] == 24 and robot.logic.counters()["received"] == 14
