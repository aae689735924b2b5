"""A relay per router: ``swarm relay --run RUN --connect EP --config FILE [--share K/OF]``.

Every robot puts its own pose on its own key, ten times a second, and on the full topology each
of those reaches every other robot as a message of its own: n^2 deliveries a period, each one a
wake-up of the receiver's zenoh thread and a Python decode. On two cores that is what ran out
first (docs/middleware.md: 100 bare zenoh clients with that fan-out saw 0.83 s of delay). Robots
tick in phase slots (``agent.robot.first_deadline``), so the poses of a slot are put within a
millisecond or two of each other; the relay subscribes to all of them, waits ``FLUSH_S`` after
the first pose of a burst, and puts the burst as one message (``wire.encode_poses``, columns a
robot decodes in a few numpy calls), a robot at most once in a message (should two of its
poses meet in one burst, on a starved machine, the later goes in a second message, so that every
pose still reaches the network model, in order). A robot then receives a handful of messages a period
instead of n - 1, and its network model still decides every link (range, loss, delay) for every
pose in them, exactly as for poses that came one by one (``Receiver.offer_batch``).

The relay validates each pose it forwards as a robot would (``wire.parse_pose`` against the id
of its key) and counts refusals by reason; it reports the counts to the supervisor on its
report key once a second and when it exits. With ``--share K/OF`` (``swarm run --routers OF``)
it forwards only the robots with ``id % OF == K``, those of its own router, so that a mesh of
routers carries each pose through one relay.

It holds a liveliness token, exits cleanly on SIGINT/SIGTERM, and by itself when the
supervisor's heartbeat (the repeated start command) has been silent for ``run.watchdog_s``
(before the first: ``run.startup_timeout_s``), like a robot, so that it never outlives its run.
"""

from __future__ import annotations

import sys
import threading
import time

import zenoh

from swarm_emulator.netmodel import session, wire

FLUSH_S = 0.002  # how long a burst gathers after its first pose (a slot's puts spread ~1 ms)
REPORT_EVERY_S = 1.0


def main(n_robots: int, run: str, connect: list[str], share: tuple[int, int], watchdog_s: float,
         startup_timeout_s: float, connect_timeout_s: float, auth=None) -> int:
    """Relay ``share`` = (K, OF), 0 <= K < OF (the CLI checks it), until stopped; returns the
    exit status."""
    stop = session.stop_on_signals()
    z = session.open_client(connect, connect_timeout_s, f"relay {share[0]}", auth)
    if z is None:
        return 1
    with z:
        return Relay(n_robots, session.Keys(run), z, share, stop).loop(watchdog_s, startup_timeout_s)


class Relay:
    def __init__(self, n_robots: int, keys: session.Keys, z: zenoh.Session, share: tuple[int, int],
                 stop: threading.Event):
        self.n, self.keys, self.z, self.stop = n_robots, keys, z, stop
        self.k, self.of = share
        self.inbox: list[tuple[bytes, str]] = []
        self.burst = threading.Event()
        self.counts: dict[str, int] = {}

    def _arrived(self, sample: zenoh.Sample) -> None:
        # in zenoh's thread: only take the bytes and wake the loop
        self.inbox.append((sample.payload.to_bytes(), str(sample.key_expr)))
        self.burst.set()

    def loop(self, watchdog_s: float, startup_timeout_s: float) -> int:
        keys, z = self.keys, self.z
        poses = z.declare_subscriber(keys.pose_all, zenoh.handlers.Callback(self._arrived, indirect=False))
        beats = z.declare_subscriber(keys.cmd_all, zenoh.handlers.RingChannel(16))
        out = z.declare_publisher(keys.relayed(self.k))
        report = z.declare_publisher(keys.relay_report(self.k))
        token = z.liveliness().declare_token(keys.relay_alive(self.k))
        started, heard = time.monotonic(), None
        report_due = started + REPORT_EVERY_S
        try:
            while not self.stop.is_set():
                if self.burst.wait(0.05):
                    time.sleep(FLUSH_S)
                    self.burst.clear()
                    self._forward(out)
                now = time.monotonic()
                while beats.try_recv() is not None:
                    heard = now
                quiet = now - (heard or started)
                if quiet > (watchdog_s if heard else startup_timeout_s):
                    print(f"relay {self.k}: no word from the supervisor for {quiet:.1f} s; exiting",
                          file=sys.stderr)
                    return session.EXIT_WATCHDOG
                if now >= report_due:
                    report_due = now + REPORT_EVERY_S
                    report.put(wire.encode_relay_report(self.counts))
            report.put(wire.encode_relay_report(self.counts))
            return 0
        finally:
            for entity in (token, poses, beats, out, report):
                entity.undeclare()

    def _forward(self, out: zenoh.Publisher) -> None:
        """Validate what arrived and put it on as batches, each holding a robot at most once
        (a robot's n-th pose of the burst goes in the n-th batch, so batches keep send order)."""
        got = self.inbox[:]
        del self.inbox[:len(got)]  # the callback may have appended meanwhile: keep those
        batches: list[list[wire.Pose]] = []
        times: dict[int, int] = {}  # robot -> its poses so far in this burst
        for payload, key in got:
            pose = wire.parse_pose(payload, self.n, key_id=session.key_id(key))
            if isinstance(pose, wire.Refusal):
                name = wire.refusal_key("pose", pose)
                self.counts[name] = self.counts.get(name, 0) + 1
            elif pose.id % self.of == self.k:  # another relay forwards the others' robots
                n = times[pose.id] = times.get(pose.id, -1) + 1
                if n == len(batches):
                    batches.append([])
                batches[n].append(pose)
        for batch in batches:
            for i in range(0, len(batch), wire.MAX_BATCH):
                out.put(wire.encode_poses(batch[i:i + wire.MAX_BATCH]))
