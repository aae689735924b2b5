"""One robot as its own OS process: ``swarm agent --id I --run RUN --connect EP --config FILE``.

At ``control.rate_hz`` of wall-clock time the loop

1. drains the supervisor's commands and the pose messages zenoh delivered (ring-channel
   subscribers polled here, so no Python runs in zenoh's callback threads);
2. offers every pose to the network model, which drops it (range, loss) or holds it until its
   delivery time, and takes what is due; neighbours not heard from for ``network.staleness_s``
   are forgotten, which is how survivors learn about failures;
3. computes its control from its own pose and those neighbours only (``agent.control``),
   integrates p' = u over the elapsed time with the speed limit, inside Q;
4. publishes its pose to the other robots, and its true state and counters to the supervisor
   on a key that bypasses the network model.

It holds a liveliness token, obeys start/stop/crash/freeze/silent/resume, exits cleanly on
SIGINT/SIGTERM, and exits by itself when the supervisor has been silent for ``run.watchdog_s``
(before the start: ``run.startup_timeout_s``), so a run whose supervisor or router died leaves
nothing behind.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time

import numpy as np
import zenoh

from swarm_emulator.agent import control
from swarm_emulator.agent.density import Grid, density_from_config
from swarm_emulator.agent.settings import RobotScenario
from swarm_emulator.netmodel import session, wire
from swarm_emulator.netmodel.link import Receiver

EXIT_WATCHDOG = 3
MAX_CLOCK_GAP_S = 60.0  # a pose sent further from our clock than this is refused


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
        return Robot(cfg, robot_id, session.Keys(run), z, stop).loop()


class Robot:
    def __init__(self, cfg: RobotScenario, robot_id: int, keys: session.Keys, z: zenoh.Session, stop: threading.Event):
        self.cfg, self.id, self.keys, self.z, self.stop = cfg, robot_id, keys, z, stop
        self.n = n = cfg.swarm.n_robots
        self.law = control.law_from_config(cfg.control)
        self.grid = Grid(cfg.environment.resolution, density_from_config(cfg.environment))
        self.receiver = Receiver(robot_id, n, cfg.swarm.seed, cfg.network)
        self.pos = control.initial_positions(n, cfg.swarm.seed, cfg.swarm.initial)[robot_id].copy()
        self.u = np.zeros(2)
        self.mode = "idle"  # until the supervisor's start; then run / frozen / silent
        self.neighbours: dict[int, tuple[int, float, np.ndarray]] = {}  # id -> seq, heard at, pos
        self.counts = {"sent": 0, "malformed_pose": 0, "malformed_cmd": 0, "late_ticks": 0,
                       "nonfinite_control": 0}
        self.started_at = time.time()
        self.last_supervisor: float | None = None

    def loop(self) -> int:
        keys, z, period = self.keys, self.z, 1.0 / self.cfg.control.rate_hz
        poll = self.cfg.network.poll_ms / 1e3
        self.poses = z.declare_subscriber(keys.pose_all, zenoh.handlers.RingChannel(max(256, 8 * self.n)))
        self.cmds = [z.declare_subscriber(k, zenoh.handlers.RingChannel(64))
                     for k in (keys.cmd(self.id), keys.cmd_all)]
        self.pose_pub = z.declare_publisher(keys.pose(self.id))
        self.truth_pub = z.declare_publisher(keys.truth(self.id))
        token = z.liveliness().declare_token(keys.robot_alive(self.id))  # last: alive means listening
        try:
            last_tick = deadline = time.monotonic()
            seq = 0
            while not self.stop.is_set():
                now = time.time()
                self._commands(now)
                if self.stop.is_set():
                    break
                if (status := self._watchdog(now)) is not None:
                    return status
                self._receive(now)
                tick = time.monotonic()
                self._step(now, min(tick - last_tick, 3 * period))  # a stalled process must not jump
                last_tick = tick
                seq += 1
                self._publish(seq)
                deadline += period
                if deadline < time.monotonic():
                    self.counts["late_ticks"] += 1
                    deadline = time.monotonic()  # do not catch up with a burst of ticks
                # Between ticks, take messages in every network.poll_ms: a pose is then
                # delivered (and its delay measured), and a command obeyed, to within poll_ms
                # rather than a whole period.
                while (left := deadline - time.monotonic()) > 0 and not self.stop.is_set():
                    time.sleep(min(left, poll))
                    now = time.time()
                    self._commands(now)
                    self._receive(now)
            self.mode = "stopped"
            self._publish(seq + 1)  # the supervisor sees the clean exit in the telemetry too
        finally:
            for entity in (token, self.pose_pub, self.truth_pub, self.poses, *self.cmds):
                entity.undeclare()
        return 0

    def _commands(self, now: float) -> None:
        for sub in self.cmds:
            while (sample := sub.try_recv()) is not None:
                msg = wire.decode_command(sample.payload.to_bytes())
                if msg is None:
                    self.counts["malformed_cmd"] += 1
                    continue
                self.last_supervisor = now
                cmd = msg["cmd"]
                if cmd == "crash":
                    os.kill(os.getpid(), signal.SIGKILL)  # an abrupt death, no clean-up at all
                elif cmd == "stop":
                    self.stop.set()
                elif (cmd == "start" and self.mode == "idle") or cmd == "resume":
                    self.mode = "run"
                elif cmd == "freeze":
                    self.mode = "frozen"
                elif cmd == "silent":
                    self.mode = "silent"

    def _watchdog(self, now: float) -> int | None:
        run = self.cfg.run
        quiet = now - (self.last_supervisor or self.started_at)
        limit = run.watchdog_s if self.last_supervisor else run.startup_timeout_s
        if quiet <= limit:
            return None
        print(f"robot {self.id}: no word from the supervisor for {quiet:.1f} s; exiting", file=sys.stderr)
        return EXIT_WATCHDOG

    def _receive(self, now: float) -> None:
        """Offer what zenoh delivered to the network model; take what it releases by ``now``."""
        while (sample := self.poses.try_recv()) is not None:
            pose = wire.decode_pose(sample.payload.to_bytes(), self.n)
            if pose is None or pose.id != session.key_id(sample.key_expr) \
                    or abs(now - pose.t) > MAX_CLOCK_GAP_S:
                # garbage, an id its key does not carry, or a send time no clock could have given
                self.counts["malformed_pose"] += 1
                continue
            self.receiver.offer(pose.id, pose.seq, pose.t, pose.p, self.pos, now)
        for d in self.receiver.release(now):
            old = self.neighbours.get(d.sender)
            if old is None or d.seq > old[0]:
                self.neighbours[d.sender] = (d.seq, now, np.array(d.position))

    def _step(self, now: float, dt: float) -> None:
        stale = [j for j, (_, heard, _) in self.neighbours.items()
                 if now - heard > self.cfg.network.staleness_s]
        for j in stale:
            del self.neighbours[j]
        if self.mode in ("idle", "frozen"):
            return  # not started, or stopped moving (frozen: keeps talking, reports its last u)
        others = np.array([p for _, _, p in self.neighbours.values()]).reshape(-1, 2)
        u = control.robot_control(self.pos, others, self.law, self.grid).u
        if not np.isfinite(u).all():
            self.counts["nonfinite_control"] += 1  # stay put rather than carry NaN forever
            return
        self.u = u
        self.pos = control.integrate(self.pos, u, dt, self.law.max_speed)

    def _publish(self, seq: int) -> None:
        sent_at = time.time()
        if self.mode != "silent":
            self.pose_pub.put(wire.encode_pose(self.id, seq, sent_at, self.pos))
            self.counts["sent"] += 1
        counters = {**self.receiver.counters(), **self.counts}
        self.truth_pub.put(wire.encode_truth(self.id, seq, sent_at, self.pos, self.u, self.mode,
                                             os.getpid(), sorted(self.neighbours), counters))
