"""One robot as its own OS process: ``swarm agent --id I --run RUN --connect EP --config FILE``.

At ``control.rate_hz`` of wall-clock time the loop

1. drains the supervisor's commands and the pose messages zenoh delivered (ring-channel
   subscribers polled here, so no Python runs in zenoh's callback threads);
2. offers every pose to the network model, which drops it (range, loss) or holds it until its
   delivery time, and takes what is due; neighbours not heard from for ``network.staleness_s``
   are forgotten, which is how survivors learn about failures;
3. computes its control from its own pose and those neighbours only (``agent.control``),
   integrates p' = u over the elapsed time with the speed limit, never past the point its law
   drives it to, inside Q;
4. publishes its pose to the other robots, and its true state and counters to the supervisor
   on a key that bypasses the network model.

What the robot decides (steps 2 and 3, its mode, its watchdog) is
:class:`agent.logic.RobotLogic`, which the simulator drives too; this module is its zenoh
driver. It holds a liveliness token, obeys start/stop/crash/freeze/silent/resume, exits cleanly
on SIGINT/SIGTERM, and exits by itself when the supervisor has been silent for
``run.watchdog_s`` (before the start: ``run.startup_timeout_s``), so a run whose supervisor or
router died leaves nothing behind.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time

import zenoh

from swarm_emulator.agent import control
from swarm_emulator.agent.logic import RobotLogic
from swarm_emulator.agent.settings import RobotScenario
from swarm_emulator.netmodel import session, wire

EXIT_WATCHDOG = 3


def main(cfg: RobotScenario, robot_id: int, run: str, connect: list[str]) -> int:
    """Run robot ``robot_id`` until stopped; returns the process exit status."""
    if not 0 <= robot_id < cfg.swarm.n_robots:
        print(f"robot {robot_id}: --id must be in [0, {cfg.swarm.n_robots})", file=sys.stderr)
        return 2
    stop = session.stop_on_signals()
    control.tune_allocator()
    z = session.open_client(connect, cfg.run.connect_timeout_s, f"robot {robot_id}")
    if z is None:
        return 1
    with z:
        return Robot(RobotLogic(cfg, robot_id, time.time()), session.Keys(run), z, stop).loop()


def next_deadline(deadline: float, now: float, period: float) -> tuple[float, bool]:
    """The next tick's deadline after the tick due at ``deadline``, and whether that one is
    already late. A late schedule restarts one period from ``now``: catching up would mean a
    burst of ticks, and a tick right away one with almost no time to integrate."""
    deadline += period
    return (now + period, True) if deadline < now else (deadline, False)


class Robot:
    """The zenoh driver of a :class:`RobotLogic`: wall clock, ring channels, liveliness."""

    def __init__(self, logic: RobotLogic, keys: session.Keys, z: zenoh.Session, stop: threading.Event):
        self.logic, self.keys, self.z, self.stop = logic, keys, z, stop
        self.id = logic.id

    def loop(self) -> int:
        keys, z, logic = self.keys, self.z, self.logic
        period = 1.0 / logic.cfg.control.rate_hz
        poll = logic.cfg.network.poll_ms / 1e3
        self.poses = z.declare_subscriber(keys.pose_all, zenoh.handlers.RingChannel(max(256, 8 * logic.n)))
        self.cmds = [z.declare_subscriber(k, zenoh.handlers.RingChannel(64))
                     for k in (keys.cmd(self.id), keys.cmd_all)]
        self.pose_pub = z.declare_publisher(keys.pose(self.id))
        self.truth_pub = z.declare_publisher(keys.truth(self.id))
        token = z.liveliness().declare_token(keys.robot_alive(self.id))  # last: alive means listening
        try:
            last_tick = deadline = time.monotonic()
            while not self.stop.is_set():
                now = time.time()
                self._commands(now)
                if self.stop.is_set():
                    break
                if (why := logic.watchdog(now)) is not None:
                    print(f"robot {self.id}: {why}; exiting", file=sys.stderr)
                    return EXIT_WATCHDOG
                self._receive(now)
                tick = time.monotonic()
                logic.tick(now, min(tick - last_tick, 3 * period))  # a stalled process must not jump
                last_tick = tick
                self._publish()
                deadline, late = next_deadline(deadline, time.monotonic(), period)
                logic.counts["late_ticks"] += int(late)
                # Between ticks, take messages in every network.poll_ms: a pose is then
                # delivered (and its delay measured), and a command obeyed, to within poll_ms
                # rather than a whole period.
                while (left := deadline - time.monotonic()) > 0 and not self.stop.is_set():
                    time.sleep(min(left, poll))
                    now = time.time()
                    self._commands(now)
                    self._receive(now)
            logic.stop()
            self._publish()  # the supervisor sees the clean exit in the telemetry too
        finally:
            for entity in (token, self.pose_pub, self.truth_pub, self.poses, *self.cmds):
                entity.undeclare()
        return 0

    def _commands(self, now: float) -> None:
        for sub in self.cmds:
            while (sample := sub.try_recv()) is not None:
                msg = wire.parse_command(sample.payload.to_bytes())
                if isinstance(msg, wire.Refusal):
                    self.logic.refuse("cmd", msg)
                    continue
                action = self.logic.obey(msg, now)
                if action == "crash":
                    os.kill(os.getpid(), signal.SIGKILL)  # an abrupt death, no clean-up at all
                elif action == "stop":
                    self.stop.set()

    def _receive(self, now: float) -> None:
        """Offer what zenoh delivered to the network model; take what it releases by ``now``."""
        while (sample := self.poses.try_recv()) is not None:
            pose = wire.parse_pose(sample.payload.to_bytes(), self.logic.n,
                                   key_id=session.key_id(sample.key_expr))
            if isinstance(pose, wire.Refusal):
                self.logic.refuse("pose", pose)  # counted by reason, dropped
                continue
            self.logic.hear(pose, now)
        self.logic.take(now)

    def _publish(self) -> None:
        logic, sent_at = self.logic, time.time()
        if (pose := logic.pose(sent_at)) is not None:
            self.pose_pub.put(wire.encode_pose(pose.id, pose.seq, pose.t, pose.p))
        self.truth_pub.put(wire.encode_truth(self.id, logic.seq, sent_at, logic.pos, logic.u,
                                             logic.mode, os.getpid(), logic.used(),
                                             logic.counters(), logic.residual))
