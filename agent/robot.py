"""One robot as its own OS process: ``swarm agent --id I --run RUN --connect EP --config FILE``.

At ``control.rate_hz`` of wall-clock time, on the wall clock's grid in one of
``PHASE_SLOTS`` phase slots (robots of a slot tick together; see :func:`first_deadline`), the loop

1. drains the supervisor's commands and the pose messages zenoh delivered, in one of two ways:

   * direct (the default): every robot's pose on its own key, from ring-channel subscribers
     polled every ``network.poll_ms`` between ticks (no Python in zenoh's threads); with a
     range-limited topology it subscribes only to the cells of Q that can hold a neighbour
     (``netmodel.spatial``), so zenoh carries O(n k) poses rather than O(n^2);
   * ``--relay``: its relay (``netmodel.relay``) runs its network model and puts it, once a
     tick, the poses that model delivers, stamped on arrival and queued by a trivial callback
     in zenoh's thread, with the commands; the loop sleeps from tick to tick (waiting at its
     deadline, up to ``DELIVERY_WAIT_SLOTS``, for the tick's message if it has not come), and
     only a crash command acts at once (the callback kills the process);
2. direct: offers every pose to the network model, which drops it (range, loss) or holds it
   until its delivery time, and takes what is due; relayed: takes what the relay delivered.
   Neighbours not heard from for ``network.staleness_s`` are forgotten, which is how
   survivors learn about failures;
3. computes its control from its own pose and those neighbours only (``agent.control``),
   integrates p' = u over the elapsed time with the speed limit, never past the point its law
   drives it to, inside Q;
4. publishes its pose to the other robots on its cell's key, and its true state to the
   supervisor on a key that bypasses the network model (with its counters once every
   ``COUNTERS_EVERY_S`` and in its last report, most often only those that changed: they are
   most of a report's encoding cost; a robot that is killed takes its last second of counts
   with it).

What the robot decides (steps 2 and 3, its mode, its watchdog) is
:class:`agent.logic.RobotLogic`, which the simulator drives too; this module is its zenoh
driver. It holds a liveliness token, obeys start/stop/crash/freeze/silent/resume, exits cleanly
on SIGINT/SIGTERM, and exits by itself when the supervisor has been silent for
``run.watchdog_s`` (before the start: ``run.startup_timeout_s``), so a run whose supervisor or
router died leaves nothing behind.
"""

from __future__ import annotations

import math
import os
import queue
import signal
import sys
import threading
import time
from collections import deque

import numpy as np
import zenoh

from swarm_emulator.agent import control
from swarm_emulator.agent.logic import RobotLogic
from swarm_emulator.agent.settings import RobotScenario
from swarm_emulator.netmodel import session, spatial, wire

EXIT_WATCHDOG = session.EXIT_WATCHDOG
PHASE_SLOTS = 4  # robots tick in this many phase slots of a period (first_deadline)
# A relayed robot whose tick's message (netmodel.relay) has not come by its deadline waits for
# it this many slots at most: on a loaded machine the message comes a few ms late, and taking it
# then costs its poses those ms, while ticking without it would cost them a period. 100 robots
# at range 0.2 (`python benchmarks/scale.py --sizes 100 --ranges 0.2 --extra "" --no-floor`),
# six runs of each alternating: p99 of the measured delay 20-176 ms (median 53) with a slot's
# wait, 55-115 ms (median 82) with half a slot's (counted to the late messages' arrival, as up to
# commit ed8ba07)
DELIVERY_WAIT_SLOTS = 1.0
COUNTERS_EVERY_S = 1.0  # how often a robot's counters ride in its truth report
# Of those, all of them ride in the first, the last and every COUNTERS_FULL_EVERY-th; the others
# carry only those that changed since the previous (at 200 robots a robot's delay histogram
# held hundreds of bins, and all of them were most of the supervisor's CPU: unpacking and
# merging). A full one now and then heals what a report the supervisor's ring dropped lost.
COUNTERS_FULL_EVERY = 10
# Robots are the load of a run; the router, the relays and the supervisor carry it. When the
# robots ask more than the machine has, a robot lowers its own priority by this much so that
# those few keep theirs: heartbeats and poses still flow and the robots' ticks come late,
# instead of the router falling behind and every robot's watchdog firing at once. An idle
# machine runs everyone as before (niceness only shares out what is contended). Only its main
# thread, the robot's Python: on Linux a thread's niceness is its own, and zenoh's threads,
# made while the session opens, keep the one they started with, so they carry the relay's
# message into the robot and its pose out at once. 200 robots at range 0.2 (`swarm run` of
# `python benchmarks/scale.py --sizes 200 --ranges 0.2 --extra "" --no-floor`'s cell), eight
# pairs alternating: intrinsic delay median 26 ms (ok in 2 of 8) with zenoh's threads at the
# usual priority, 43 ms (ok in 1) with main's os.nice moved before its open_client
NICENESS = 5


def main(cfg: RobotScenario, robot_id: int, run: str, connect: list[str], auth=None,
         relay: bool = False, ready=None, law=None) -> int:
    """Run robot ``robot_id`` until stopped; returns the process exit status. ``auth``: its
    credentials for a secured router (``netmodel.security``); ``relay``: take the other robots'
    poses from the run's relays (``netmodel.relay``) instead of from every robot's own key;
    ``ready``: called once its liveliness token is declared (a fork server's robot tells the
    runner so, experiments/run/forkserver.py); ``law``: the scenario's law, built by the caller
    (None: built here)."""
    if not 0 <= robot_id < cfg.swarm.n_robots:
        print(f"robot {robot_id}: --id must be in [0, {cfg.swarm.n_robots})", file=sys.stderr)
        return 2
    stop = session.stop_on_signals()
    control.tune_allocator()
    z = session.open_client(connect, cfg.run.connect_timeout_s, f"robot {robot_id}", auth)
    if z is None:
        return 1
    os.nice(NICENESS)  # this thread only, after zenoh's threads started: they keep theirs
    with z:
        return Robot(RobotLogic(cfg, robot_id, time.time(), law=law), session.Keys(run), z, stop, relay).loop(ready)


def first_deadline(wall: float, mono: float, period: float, robot_id: int) -> float:
    """The monotonic time of a robot's first tick: on the wall clock's grid of ``period``, in
    phase slot ``robot_id % PHASE_SLOTS`` (slots PHASE_SLOTS apart within a period).

    Robots of one slot tick together, so their poses reach each receiver in bursts that zenoh
    carries in fewer wake-ups. Measured with 30 direct robots (``PHASE_SLOTS = 30`` against 4,
    ``git show 0ccbe4a:docs/benchmarks.md``): 1.36 cores for the whole run against 1.60 with
    evenly spread ticks, for a mean delay of 7.8 ms against 4.5 ms (a receiver is busy in its
    own slot's burst); bare zenoh clients show the same (docs/middleware.md,
    ``benchmarks/probe_phase.py``). More than one slot keeps that burst short."""
    phase = (robot_id % PHASE_SLOTS) * period / PHASE_SLOTS
    wait = (phase - wall) % period
    return mono + (wait if wait > 1e-3 else wait + period)


def next_deadline(deadline: float, now: float, period: float) -> tuple[float, bool]:
    """The next tick's deadline after the tick due at ``deadline``, and whether that one is
    already late. A late schedule skips to the first deadline of its grid at least half a
    period after ``now``: catching up would mean a burst of ticks, a tick right away one with
    almost no time to integrate, and leaving the grid would leave the robot's phase slot."""
    deadline += period
    if deadline >= now:
        return deadline, False
    return deadline + period * math.ceil((now + period / 2 - deadline) / period - 1e-9), True


class Robot:
    """The zenoh driver of a :class:`RobotLogic`: wall clock, ring channels (direct) or
    stamping callbacks (relayed), liveliness."""

    def __init__(self, logic: RobotLogic, keys: session.Keys, z: zenoh.Session, stop: threading.Event,
                 relay: bool = False):
        self.logic, self.keys, self.z, self.stop, self.relay = logic, keys, z, stop, relay
        self.id = logic.id
        net = logic.cfg.network
        self.cells = spatial.CellGrid(net.range if net.topology == "disk" else None)
        self._centre: np.ndarray | None = None  # where the pose subscriptions were made
        self.pose_subs: dict[tuple[int, int] | None, zenoh.Subscriber] = {}  # None: all cells
        self.pose_pubs: dict[tuple[int, int], zenoh.Publisher] = {}
        self._ring = max(256, 8 * logic.n)  # a few periods of every robot's poses
        self._counters_due = -math.inf
        self._counters_sent: dict[str, int | float] = {}  # the counters of the previous report
        self._counters_reports = 0
        # With a relay, zenoh's thread only stamps and queues what arrives (a message and a few
        # commands a period) and the loop sleeps until its tick: on this kind of VM every
        # wake-up costs 30-220 us of CPU (docs/middleware.md), and polling made 200 a second.
        # The relay's messages as they come, (arrival, payload): a SimpleQueue, whose put in
        # zenoh's thread and wait at the deadline run in C (an Event's set and wait were
        # Python-level lock juggling on both sides); and those taken from it, not yet taken in.
        self.inbox: queue.SimpleQueue[tuple[float, bytes]] = queue.SimpleQueue()
        self.batches: deque[tuple[float, bytes]] = deque(maxlen=64)  # 64 periods' messages
        # whether its relay's messages can be of the usual kind (wire.parse_few_deliveries):
        # a unicycle's carry headings and a talking law's its messages, so theirs never are,
        # and trying would unpack each of them twice
        self._scalars = not (logic.unicycle or logic.talks)
        self.orders: deque[dict | wire.Refusal] = deque(maxlen=64)
        self.relayed: zenoh.Subscriber | None = None
        self._awake = time.monotonic()  # when the loop last woke (for _stalled)
        self._stall: str | None = None

    def _stamped(self, sample: zenoh.Sample) -> None:
        self.inbox.put((time.time(), sample.payload.to_bytes()))

    def _await_delivery(self, wait: float) -> None:
        """At a relayed robot's deadline: if nothing came since the last tick (which took every
        message in), wait up to ``wait`` seconds for its tick's message."""
        if not self.batches and self.inbox.empty():
            try:
                self.batches.append(self.inbox.get(timeout=wait))
            except queue.Empty:
                pass

    def _ordered(self, sample: zenoh.Sample) -> None:
        msg = wire.parse_command(sample.payload.to_bytes())  # pure: safe in zenoh's thread
        if not isinstance(msg, wire.Refusal) and msg["cmd"] == "crash":
            os.kill(os.getpid(), signal.SIGKILL)  # at once, as between polls; nothing to decide
        self.orders.append(msg)  # every other command takes effect at the tick anyway

    def loop(self, ready=None) -> int:
        keys, z, logic = self.keys, self.z, self.logic
        period = 1.0 / logic.cfg.control.rate_hz
        poll = logic.cfg.network.poll_ms / 1e3
        wait = DELIVERY_WAIT_SLOTS * period / PHASE_SLOTS
        if self.relay:
            self.relayed = z.declare_subscriber(
                keys.relayed(self.id), zenoh.handlers.Callback(self._stamped, indirect=False))
            self.cmds = [z.declare_subscriber(k, zenoh.handlers.Callback(self._ordered, indirect=False))
                         for k in (keys.cmd(self.id), keys.cmd_all)]
        else:
            self._subscribe_near()
            self.cmds = [z.declare_subscriber(k, zenoh.handlers.RingChannel(64))
                         for k in (keys.cmd(self.id), keys.cmd_all)]
        self.truth_pub = z.declare_publisher(keys.truth(self.id))
        token = z.liveliness().declare_token(keys.robot_alive(self.id))  # last: alive means listening
        if ready is not None:
            ready()
        try:
            deadline = first_deadline(time.time(), time.monotonic(), period, self.id)
            last_tick = deadline - period
            while not self.stop.is_set():
                # Direct: between ticks, take messages in every network.poll_ms, so that a pose
                # is delivered (and its delay measured), and a command obeyed, to within
                # poll_ms rather than a whole period. Relayed: callbacks stamp and queue them.
                while (left := deadline - time.monotonic()) > 0 and not self.stop.is_set():
                    if self.relay:
                        time.sleep(left)  # a signal's stop is seen at the tick
                        continue
                    time.sleep(min(left, poll))
                    if self._stalled():
                        break
                    now = time.time()
                    self._commands(now)
                    self._receive(now)
                if self.relay and not self.stop.is_set():
                    self._await_delivery(wait)
                now = time.time()
                if not self._stalled():  # else the heartbeats queued meanwhile must not count
                    self._commands(now)
                if self.stop.is_set():
                    break
                if (why := self._stall or logic.watchdog(now)) is not None:
                    print(f"robot {self.id}: {why}; exiting", file=sys.stderr)
                    return EXIT_WATCHDOG
                self._receive(now)
                tick = time.monotonic()
                logic.tick(now, min(tick - last_tick, 3 * period))  # a stalled process must not jump
                last_tick = tick
                self._publish()
                self._subscribe_near()
                due = deadline
                deadline, late = next_deadline(deadline, time.monotonic(), period)
                logic.counts["late_ticks"] += int(late)
                # the periods a late schedule skipped (supervisor.fidelity's missed ticks)
                logic.counts["missed_ticks"] += round((deadline - due) / period) - 1
            logic.stop()
            self._publish(final=True)  # the supervisor sees the clean exit in the telemetry too
        finally:
            for entity in (token, *self.pose_pubs.values(), self.truth_pub, *self.pose_subs.values(),
                           *self.cmds, *([self.relayed] if self.relayed else [])):
                entity.undeclare()
        return 0

    def _stalled(self) -> str | None:
        """Why the robot must give up if it did not run for longer than ``run.watchdog_s``
        since it last woke (stopped by SIGSTOP, a frozen VM, a machine that gave it no CPU for
        that long, a law's tick that long): it heard no heartbeat meanwhile, and the supervisor
        has lost it by then, so it exits as its watchdog would rather than come back on the
        strength of heartbeats queued while it did not run. None otherwise."""
        now = time.monotonic()
        gap, self._awake = now - self._awake, now
        if self._stall is None and gap > self.logic.cfg.run.watchdog_s:
            self._stall = f"stopped for {gap:.1f} s, longer than run.watchdog_s"
        return self._stall

    def _subscribe_near(self) -> None:
        """Subscribe to the pose cells that can hold a neighbour (netmodel.spatial), again
        whenever the robot has moved far enough for that set to change."""
        if self.relay or not self.cells.moved_out(self._centre, self.logic.pos):
            return
        self._centre = self.logic.pos.copy()
        want = self.cells.cells_near(self._centre) if self.cells.partitioned else {None}
        for c in set(self.pose_subs) - want:
            self.pose_subs.pop(c).undeclare()
        for c in want - set(self.pose_subs):
            key = self.keys.pose_all if c is None else self.keys.pose_cell(c)
            self.pose_subs[c] = self.z.declare_subscriber(key, zenoh.handlers.RingChannel(self._ring))

    def _orders(self):
        """The commands (or their refusals) that arrived since the last call."""
        if self.relay:
            while self.orders:
                yield self.orders.popleft()
            return
        for sub in self.cmds:
            while (sample := sub.try_recv()) is not None:
                yield wire.parse_command(sample.payload.to_bytes())

    def _commands(self, now: float) -> None:
        for msg in self._orders():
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
        if self.relay:
            self._receive_relayed(now)
        for sub in self.pose_subs.values():
            while (sample := sub.try_recv()) is not None:
                pose = wire.parse_pose(sample.payload.to_bytes(), self.logic.n,
                                       key_id=session.key_id(sample.key_expr),
                                       message_bytes=self.logic.message_bytes)
                if isinstance(pose, wire.Refusal):
                    self.logic.refuse("pose", pose)  # counted by reason, dropped
                    continue
                self.logic.hear(pose, now)
        self.logic.take(now)

    def _receive_relayed(self, now: float) -> None:
        """Take in the relay's messages that arrived since the last tick (one a tick), in the
        order they came; one put for a later tick (which a tick run late finds waiting) waits
        for it, as its poses may not be due yet."""
        ahead = 0.5 / (self.logic.cfg.control.rate_hz * PHASE_SLOTS)  # clocks a few ms apart
        while not self.inbox.empty():  # (the loop is its only reader)
            self.batches.append(self.inbox.get_nowait())
        while self.batches:
            arrived, payload = self.batches.popleft()
            # the usual message in Python scalars; any other as parse_deliveries says
            few = wire.parse_few_deliveries(payload, self.logic.n) if self._scalars else None
            if few is not None and few.tick <= now + ahead and self.logic.take_few_decided(few, arrived, now):
                continue
            got = wire.parse_deliveries(payload, self.logic.n, self.logic.message_bytes)
            if isinstance(got, wire.Refusal):
                self.logic.refuse("pose", got)
                continue
            msg, refused = got
            if msg.tick > now + ahead:
                self.batches.appendleft((arrived, payload))  # parsed again at its tick
                return
            for reason, count in refused.items():
                self.logic.refuse("pose", reason, count)
            self.logic.take_decided(msg, arrived, now)

    def _publish(self, final: bool = False) -> None:
        """The pose on its cell's key, and the truth; the counters ride along once every
        COUNTERS_EVERY_S and in the last report (encoding them is most of a report's cost), in
        most reports only those that changed (COUNTERS_FULL_EVERY)."""
        logic, sent_at, pub = self.logic, time.time(), None
        if (pose := logic.pose(sent_at)) is not None:
            cell = self.cells.cell(pose.p)
            if (pub := self.pose_pubs.get(cell)) is None:
                pub = self.pose_pubs[cell] = self.z.declare_publisher(self.keys.pose(self.id, cell))
            encoded = wire.encode_pose(pose.id, pose.seq, pose.t, pose.p, pose.message, pose.heading)
        counters, full = {}, True
        # a new kind of law error goes out at once: the supervisor records it as an event
        if final or sent_at >= self._counters_due or logic.new_law_errors:
            logic.new_law_errors.clear()
            self._counters_due = sent_at + COUNTERS_EVERY_S
            counters, sent = logic.counters(), self._counters_sent
            self._counters_sent = counters
            full = final or self._counters_reports % COUNTERS_FULL_EVERY == 0
            self._counters_reports += 1
            if not full:
                counters = {k: v for k, v in counters.items() if sent.get(k) != v}
        truth = wire.encode_truth(self.id, logic.seq, sent_at, logic.pos, logic.u, logic.mode, os.getpid(),
                                  logic.used(), counters, logic.residual, logic.report, logic.heading, full)
        # both put one right after the other: at 200 robots a tick's publishing took a fifth less
        # CPU so than with a put after each encoding (a probe of each phase's thread CPU, not
        # kept: docs/benchmarks.md says how to re-measure), zenoh's thread, we think, sending
        # both at one wake-up more often
        if pub is not None:
            pub.put(encoded)
        self.truth_pub.put(truth)
