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

from swarm_emulator.experiments import config as C
from swarm_emulator.experiments import runner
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
        runner.stop_all([runner.Child("relay", relay, tmp_path)])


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
        bad_poses = [b"\xff\x00garbage", msgpack.packb({"v": 2, "id": 1, "seq": 1, "t": time.time(),
                                                        "p": [0.5, 0.5]}),
                     msgpack.packb({"v": 1, "id": 1, "seq": 1, "t": time.time(), "p": [1.5, 0.5]})]
        for payload in bad_poses:
            z.put(keys.pose(1), payload)
        z.put(keys.pose(3), wire.encode_pose(1, 1, time.time(), (0.5, 0.5)))  # on another's key
        z.put(keys.relayed(7), b"\x93not a batch")  # every robot decodes the relays' batches
        z.put(keys.relayed(7), wire.encode_poses([wire.Pose(1, 10**6, time.time(), (0.5, math.inf))]))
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
    # the relay's refusals once each, the bad batches by each of the 4 robots
    assert by_reason["pose"] == {"malformed": 1 + 4 + 4, "version": 1, "outside_q": 1, "key_mismatch": 1}


@pytest.mark.parametrize("late", [False, True])
def test_a_robot_takes_in_its_relayed_slots_at_once_as_it_would_one_by_one(late):
    # Robot 0's driver merges the slots that arrived since its last tick into one batch; with
    # a tick late by a period, a robot is in two of them and they go one by one. Either way
    # the neighbour table and the counters are those of the slots offered one at a time.
    from swarm_emulator.agent.logic import RobotLogic
    from swarm_emulator.agent.robot import Robot

    cfg = C.load(None, ["swarm.n_robots=12", "network.range=0.5", "network.latency_ms=30"])
    merged, alone = RobotLogic(cfg, 0, 0.0), RobotLogic(cfg, 0, 0.0)
    merged.receiver.stamped = alone.receiver.stamped = True
    robot = Robot(merged, session.Keys("t"), None, threading.Event(), relay=True)
    rng = np.random.default_rng(3)
    for period in range(2 if late else 1):
        for slot in range(4):
            sent = 100.0 + period * 0.1 + slot * 0.025
            poses = [wire.Pose(j, period + 1, sent, tuple(rng.uniform(0, 1, 2))) for j in range(slot, 12, 4)]
            payload, at = wire.encode_poses(poses), sent + 0.002
            robot.batches.append((at, payload))
            alone.hear_batch(wire.parse_poses(payload, 12)[0], at)
    robot._receive_relayed()
    for logic in (merged, alone):
        logic.take(100.3)
    assert merged.used() == alone.used() and len(merged.used()) > 0
    assert np.array_equal(merged._nb_pos, alone._nb_pos) and np.array_equal(merged._nb_seq, alone._nb_seq)
    assert merged.counters() == alone.counters()


def test_a_relay_puts_a_robot_at_most_once_in_a_message():
    # two poses of robot 1 in one burst (a starved relay): the later goes in a second message,
    # so every batch holds each robot once and the batches keep send order; a bad pose is
    # counted, and robot 2 belongs to the other relay of two
    from swarm_emulator.netmodel.relay import Relay

    keys, put = session.Keys("t"), []
    relay = Relay(6, keys, None, (1, 2), threading.Event())
    for pose in (wire.Pose(1, 4, 1.0, (0.1, 0.1)), wire.Pose(5, 4, 1.0, (0.5, 0.5)),
                 wire.Pose(1, 5, 1.1, (0.2, 0.2)), wire.Pose(2, 5, 1.1, (0.3, 0.3))):
        relay.inbox.append((wire.encode_pose(pose.id, pose.seq, pose.t, pose.p), keys.pose(pose.id)))
    relay.inbox.append((b"\x00", keys.pose(1)))

    class Out:
        def put(self, payload):
            put.append(wire.parse_poses(payload, 6)[0])

    relay._forward(Out())
    assert [(b.ids.tolist(), b.seqs.tolist()) for b in put] == [([1, 5], [4, 4]), ([1], [5])]
    assert relay.counts == {"refused_pose_malformed": 1} and relay.inbox == []
