"""A relay per router that decides the network for its robots: ``swarm relay --run RUN
--connect EP --config FILE [--share K/OF]``.

Without a relay every robot hears every pose of the swarm (or of the cells near it) and its own
network model drops most of them; with 100 robots on two cores, decoding, offering and taking in
those poses was more than half of a robot's tick, and the robots together asked for more CPU
than the machine has (docs/benchmarks.md, rows ``scale-direct`` and ``scale-100``). The relay is
where every pose passes anyway, so it runs the network model of each robot it serves
(:class:`Decider`: one ``netmodel.link.Receiver`` per robot, the very class and streams a robot
uses by itself, the range of all of them decided in one matrix) and puts to each robot, in one
message a tick of that robot (``wire.encode_deliveries``), only the poses its model delivers by
then. A robot then decodes its k neighbours once a period instead of the swarm four times.

When. Robots tick on the wall clock's grid in ``slots`` phase slots (``agent.robot``), so the
relay knows each robot's next tick T. What the robot does with a pose happens at its ticks
only, so a pose that arrives before T serves it as well as one that arrived earlier: each
pose's delay counts from its availability (the later of its arrival at the relay and its model
release), which the message carries. Half a slot before T (``lead``), when the slot before has
ticked and published, the relay takes in what arrived and puts each robot of T's slot one
message: what its model releases by T (a pose due between the message and the tick included:
it would have been in the robot's own queue at T). The robot waits at T for that message (at
most ``agent.robot.DELIVERY_WAIT_SLOTS`` of a slot), so on a loaded machine a message that
comes late costs its poses the time from T until it came, not a period
(``Receiver.take_decided`` adds to each pose's delay the time from T until the robot took the
message in). One message a tick, not two: each wakes the robot's process, and a wake-up costs
tens of microseconds of CPU on this kind of machine (docs/middleware.md). A pose that reached
the relay after the message for T but was available before T is used a tick later than a robot
of its own would have used it, so its availability counts as just after T.

Whose positions. A receiver's range is decided at its latest pose, which is where the robot
is between ticks: as a robot's own model decides. A receiver is served from its first pose on
(before that the relay cannot place it, and it may not yet listen); a silent robot
(``silent`` failure) is decided at its last pose. Under ``--share K/OF`` (``swarm run
--routers OF``) the relay serves the robots with ``id % OF == K``, those of its own router, and
hears every pose through the mesh.

A law's message rides with its pose, as opaque bytes the relay never decodes: each pose's goes
with it into the robot's deliveries (``Decider`` keeps it with the pose until every receiver's
model has released or dropped it).

It validates each pose as a robot would (``wire.parse_pose`` against the id of its key) and
counts refusals by reason; it reports the counts to the supervisor once a second and when it
exits. It holds a liveliness token, exits cleanly on SIGINT/SIGTERM, and by itself when the
supervisor's heartbeat (the repeated start command) has been silent for ``run.watchdog_s``
(before the first: ``run.startup_timeout_s``), like a robot, so it never outlives its run.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import zenoh

from swarm_emulator.netmodel import session, wire
from swarm_emulator.netmodel.link import Receiver
from swarm_emulator.netmodel.settings import NetworkConfig
from swarm_emulator.netmodel.topology import admit_matrix, topology_from_config

REPORT_EVERY_S = 1.0
WATCH_EVERY_S = 0.05  # the longest sleep: heartbeats and a stop are seen this often


def main(net: NetworkConfig, n_robots: int, seed: int, rate_hz: float, slots: int, run: str,
         connect: list[str], share: tuple[int, int], watchdog_s: float, startup_timeout_s: float,
         connect_timeout_s: float, auth=None) -> int:
    """Relay ``share`` = (K, OF), 0 <= K < OF (the CLI checks it), until stopped; returns the
    exit status."""
    stop = session.stop_on_signals()
    z = session.open_client(connect, connect_timeout_s, f"relay {share[0]}", auth, burst_queue=True)
    if z is None:
        return 1
    serves = range(share[0], n_robots, share[1])
    with z:
        return Relay(Decider(serves, n_robots, seed, net, slots), session.Keys(run), z, share[0],
                     1.0 / rate_hz, stop).loop(watchdog_s, startup_timeout_s)


class Decider:
    """The network models of the robots ``serves`` of a swarm of ``n_robots``, fed every pose.

    Pure: no clock, no zenoh. :meth:`hear` offers poses (each robot at most once per call) to
    every served receiver; :meth:`due` gives, for the served receivers of one phase slot
    (``id % slots``), what each one's model delivers by a time, and its counts. Each receiver
    decides exactly as a robot's own ``Receiver`` fed the same poses at the same times and
    positions would (tested against it):

    * on a network with no loss, one fixed delay and no knn (``Receiver.deterministic``) a
      pose's fate is its range and its release ``sent_at + latency``, so every receiver's range
      is one row of one matrix per lot of poses and nothing is done per link;
    * otherwise each served robot has its ``Receiver`` (its streams, queue and counters) and
      the poses go through it, one Python call per admitted pose and link, as in the robot.
    """

    def __init__(self, serves: Sequence[int], n_robots: int, seed: int, net: NetworkConfig,
                 slots: int = 1):
        self.n, self.slots = n_robots, slots
        self.message_bytes = net.max_message_bytes
        self.ids = np.array(sorted(serves), dtype=np.int64)
        # the slots that hold a robot served here (with K relays, about slots / K of them when
        # K divides it): the only ones to keep lots for and wake up for
        self.active = sorted(set((self.ids % slots).tolist())) or [0]
        probe = Receiver(0, max(1, n_robots), seed, net)
        self.bulk = probe.deterministic
        self.latency = probe.fixed_delay
        self.topology = topology_from_config(net)
        self.seq = np.full(n_robots, -1, dtype=np.int64)  # newest pose heard of each robot
        self.pos = np.zeros((n_robots, 2))  # ... and where it was
        self._served = np.zeros(len(self.ids), dtype=bool)  # by row: heard from yet
        if self.bulk:
            # per row: received, dropped_loss, dropped_range, reordered, queued, delivered
            # (Receiver.link_counts)
            self.counts = np.zeros((len(self.ids), 6), dtype=np.int64)
            # per slot: lots not yet delivered whole to its receivers, with what is left of each
            self.pending: list[list[tuple[_Lot, np.ndarray]]] = [[] for _ in range(slots)]
        else:
            self.rx = {int(i): Receiver(int(i), n_robots, seed, net) for i in self.ids}
            for rx in self.rx.values():
                rx.measured = False  # the robot measures its delays itself
            # the message and heading of poses some receiver's queue may still release, by
            # (sender, seq), of those that had either
            self.extras: dict[tuple[int, int], tuple[bytes | None, float]] = {}

    def hear(self, ids: np.ndarray, seqs: np.ndarray, t: np.ndarray, p: np.ndarray,
             at: np.ndarray, messages: np.ndarray | None = None,
             headings: np.ndarray | None = None) -> None:
        """Offer poses (distinct ``ids``) that reached the relay at ``at`` to every served
        receiver, each receiver at its latest position (its own pose among these included);
        ``messages``: the encoded message each came with (an object array, None where one
        came with none), or None when none did; ``headings``: theirs (NaN where one had none),
        or None when none had."""
        newer = seqs > self.seq[ids]
        self.seq[ids[newer]], self.pos[ids[newer]] = seqs[newer], p[newer]
        self._served |= self.seq[self.ids] >= 0
        rows = np.flatnonzero(self._served)
        if not len(ids) or not len(rows):
            return
        receivers = self.ids[rows]
        admits = admit_matrix(self.topology, receivers, ids, self.pos[receivers], p)
        if not self.bulk:
            for row, r in enumerate(receivers.tolist()):
                self.rx[r].offer_batch(ids, seqs, t, p, self.pos[r], at,
                                       None if admits is None else admits[row])
            if messages is not None or headings is not None:
                with_message = np.zeros(len(ids), bool) if messages is None else messages != None  # noqa: E711
                with_heading = np.zeros(len(ids), bool) if headings is None else ~np.isnan(headings)
                for k in np.flatnonzero(with_message | with_heading).tolist():
                    self.extras[int(ids[k]), int(seqs[k])] = (
                        None if messages is None else messages[k],
                        math.nan if headings is None else float(headings[k]))
            return
        own = receivers[:, None] == ids[None, :]  # a receiver's own pose is not offered to it
        admits &= ~own
        offered = len(ids) - own.sum(axis=1)
        taken = admits.sum(axis=1)
        self.counts[rows, 0] += offered
        self.counts[rows, 2] += offered - taken
        self.counts[rows, 4] += taken
        full = np.zeros((len(self.ids), len(ids)), dtype=bool)
        full[rows] = admits
        if messages is None:
            messages = np.full(len(ids), None, dtype=object)
        if headings is None:
            headings = np.full(len(ids), math.nan)
        lot = _Lot(ids, seqs, t, p, t + self.latency, at, messages, headings, full)
        for s in self.active:
            self.pending[s].append((lot, np.ones(len(ids), dtype=bool)))

    def due(self, slot: int, by: float) -> list[tuple[int, wire.PoseBatch, np.ndarray, tuple, np.ndarray, np.ndarray]]:
        """For each served receiver of phase slot ``slot``: its id, the poses its model
        releases by ``by`` (each sender's in send order), when each became available, its
        counts (``Receiver.link_counts``) after that release, the messages the poses came
        with (an object array, None where one came with none) and their headings (NaN where
        one had none)."""
        rows = np.flatnonzero(self._served & (self.ids % self.slots == slot))
        if not self.bulk:
            out = [self._released(int(r), by) for r in self.ids[rows]]
            if len(self.extras) > sum(rx.held() for rx in self.rx.values()):
                held = set().union(*(rx.held_keys() for rx in self.rx.values()))
                self.extras = {k: m for k, m in self.extras.items() if k in held}
            return out
        # the poses of every lot now due, joined once in send order, and which receiver
        # admits which; each receiver then takes its columns of that
        parts, admitted, keep = [], [], []
        for lot, left in self.pending[slot]:
            now_due = left & (lot.release <= by)
            if now_due.any():
                cols = np.flatnonzero(now_due)
                parts.append([getattr(lot, f)[cols] for f in _Lot.COLUMNS])
                admitted.append(lot.admits[np.ix_(rows, cols)])
                left &= ~now_due
            if left.any():
                keep.append((lot, left))
        self.pending[slot] = keep
        if parts:
            ids, seqs, t, p, release, at, msg, head = (np.concatenate(c) for c in zip(*parts))
            admits = np.concatenate(admitted, axis=1)
        else:
            ids = seqs = np.zeros(0, np.int64)
            t = release = at = head = np.zeros(0)
            p = np.zeros((0, 2))
            msg = np.zeros(0, dtype=object)
            admits = np.zeros((len(rows), 0), dtype=bool)
        available = np.maximum(release, at)
        taken = admits.sum(axis=1)
        self.counts[rows, 4] -= taken
        self.counts[rows, 5] += taken
        out = []
        for r, c, m in zip(self.ids[rows].tolist(), self.counts[rows].tolist(), admits):
            k = m.nonzero()[0]  # each column by index: one scan of the mask, not one a column
            out.append((r, wire.PoseBatch(ids[k], seqs[k], t[k], p[k]), available[k], tuple(c), msg[k], head[k]))
        return out

    def _released(self, r: int, by: float) -> tuple[int, wire.PoseBatch, np.ndarray, tuple, np.ndarray, np.ndarray]:
        """:meth:`due` for one receiver with a ``Receiver`` of its own."""
        rx, ids, seqs, sent, xy, avail = self.rx[r], [], [], [], [], []
        released = rx.release(by, self.pos[r])
        msg = np.empty(len(released), dtype=object)
        head = np.full(len(released), math.nan)
        for k, d in enumerate(released):
            ids.append(d.sender), seqs.append(d.seq), sent.append(d.sent_at), xy.append(d.position)
            avail.append(max(d.release_time, d.offered_at))
            msg[k], head[k] = self.extras.get((d.sender, d.seq), (None, math.nan))
        # (such a Receiver is not deterministic: offer_batch queued each pose on its heap)
        return r, wire.PoseBatch(np.array(ids, np.int64), np.array(seqs, np.int64), np.array(sent, float),
                                 np.array(xy, float).reshape(-1, 2)), np.array(avail, float), \
            rx.link_counts(), msg, head


@dataclass(frozen=True, slots=True)
class _Lot:
    """Poses heard together on a deterministic network, and which receiver admits which."""

    COLUMNS: ClassVar[tuple[str, ...]] = ("ids", "seqs", "t", "p", "release", "at", "msg", "heading")
    ids: np.ndarray
    seqs: np.ndarray
    t: np.ndarray
    p: np.ndarray
    release: np.ndarray  # sent_at + the fixed delay
    at: np.ndarray  # arrival at the relay
    msg: np.ndarray  # the encoded message each came with, or None (objects)
    heading: np.ndarray  # the heading each came with, or NaN
    admits: np.ndarray  # (receivers, poses): the range, rows of receivers not served yet False


def next_tick(now: float, period: float, phase: float) -> float:
    """The first wall-clock time after ``now`` on the grid of ``period`` at ``phase``."""
    return phase + period * math.floor((now - phase) / period + 1.0)


class Relay:
    """The zenoh driver of a :class:`Decider`: poses in by a callback, one message per served
    robot per tick, refusals reported, heartbeat watched."""

    def __init__(self, decider: Decider, keys: session.Keys, z: zenoh.Session, k: int,
                 period: float, stop: threading.Event):
        self.decider, self.keys, self.z, self.k, self.stop = decider, keys, z, k, stop
        self.period, self.slots = period, decider.slots
        self.lead = period / self.slots / 2  # a tick's message goes this long before the tick
        self.inbox: list[tuple[float, bytes, str]] = []
        self.counts: dict[str, int] = {}
        self.pubs: dict[int, zenoh.Publisher] = {}

    def _arrived(self, sample: zenoh.Sample) -> None:
        # in zenoh's thread: only stamp and take the bytes
        self.inbox.append((time.time(), sample.payload.to_bytes(), str(sample.key_expr)))

    def loop(self, watchdog_s: float, startup_timeout_s: float) -> int:
        keys, z = self.keys, self.z
        poses = z.declare_subscriber(keys.pose_all, zenoh.handlers.Callback(self._arrived, indirect=False))
        beats = z.declare_subscriber(keys.cmd_all, zenoh.handlers.RingChannel(16))
        report = z.declare_publisher(keys.relay_report(self.k))
        token = z.liveliness().declare_token(keys.relay_alive(self.k))
        started, heard = time.monotonic(), None
        report_due = started + REPORT_EVERY_S
        phase = self.period / self.slots
        ticks = [next_tick(time.time(), self.period, s * phase) for s in range(self.slots)]
        try:
            while not self.stop.is_set():
                s = min(self.decider.active, key=ticks.__getitem__)
                left = ticks[s] - self.lead - time.time()
                if left > 0:
                    time.sleep(min(left, WATCH_EVERY_S))
                else:
                    self.take_in()
                    self.put_due(s, ticks[s])
                    ticks[s] = next_tick(max(ticks[s], time.time() - self.lead), self.period, s * phase)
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
            for entity in (token, poses, beats, report, *self.pubs.values()):
                entity.undeclare()

    def take_in(self) -> None:
        """Validate what arrived and offer it to the models, a robot at most once per offer
        (a robot's n-th pose of the lot in the n-th offer, so each link sees send order)."""
        got = self.inbox[:]
        del self.inbox[:len(got)]  # the callback may have appended meanwhile: keep those
        rounds: list[list[tuple[float, wire.Pose]]] = []
        times: dict[int, int] = {}  # robot -> its poses so far in this lot
        for at, payload, key in got:
            pose = wire.parse_pose(payload, self.decider.n, key_id=session.key_id(key),
                                   message_bytes=self.decider.message_bytes)
            if not isinstance(pose, wire.Refusal) and abs(at - pose.t) > wire.MAX_CLOCK_GAP_S:
                pose = wire.Refusal.CLOCK_GAP  # as a robot refuses it (it would never be due)
            if isinstance(pose, wire.Refusal):
                name = wire.refusal_key("pose", pose)
                self.counts[name] = self.counts.get(name, 0) + 1
                continue
            n = times[pose.id] = times.get(pose.id, -1) + 1
            if n == len(rounds):
                rounds.append([])
            rounds[n].append((at, pose))
        for lot in rounds:
            messages = headings = None
            if any(q.message is not None for _, q in lot):
                messages = np.empty(len(lot), dtype=object)
                for k, (_, q) in enumerate(lot):
                    messages[k] = q.message
            if any(q.heading is not None for _, q in lot):
                headings = np.array([math.nan if q.heading is None else q.heading for _, q in lot])
            self.decider.hear(np.array([q.id for _, q in lot], np.int64),
                              np.array([q.seq for _, q in lot], np.int64),
                              np.array([q.t for _, q in lot]), np.array([q.p for _, q in lot]),
                              np.array([at for at, _ in lot]), messages, headings)

    def put_due(self, slot: int, tick: float) -> None:
        """Put to each served robot of phase slot ``slot`` what its model delivers by its tick
        at ``tick`` and has not yet delivered, even when that is nothing (its counts are news,
        and the robot waits for it)."""
        held_over = np.nextafter(tick - self.period, math.inf)  # see the module docstring
        for r, poses, available, counts, messages, headings in self.decider.due(slot, tick):
            if (pub := self.pubs.get(r)) is None:
                pub = self.pubs[r] = self.z.declare_publisher(self.keys.relayed(r), **session.DELIVERY_QOS)
            available = np.maximum(available, held_over)
            if len(poses.ids) <= wire.MAX_BATCH:  # the usual case: one message
                pub.put(wire.encode_deliveries(tick, poses.ids, poses.seqs, poses.t, poses.p, available,
                                               counts, messages, headings))
                continue
            for a in range(0, len(poses.ids), wire.MAX_BATCH):
                part = slice(a, a + wire.MAX_BATCH)
                pub.put(wire.encode_deliveries(tick, poses.ids[part], poses.seqs[part], poses.t[part],
                                               poses.p[part], available[part], counts, messages[part],
                                               headings[part]))
