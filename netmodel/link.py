"""The receiving side of the emulated network: one :class:`Receiver` per robot.

Zenoh carries every pose to every robot almost instantly, so the network a robot experiences is
decided here, per message, in three steps: does the topology admit the sender (range), is the
message lost (loss), and when does it reach the control loop (delay). Range comes first, so a
message out of range never consumes a loss draw and is never counted as lost: the two counters
answer different questions ("was the sender a neighbour?" vs "did the channel fail?").

Admitted messages wait in a delay queue, a heap of ``(release_time, counter, message)`` as in a
discrete-event simulator's event list (Mesa's DEVS ``EventList`` has the same shape); the counter
breaks ties in offer order and means messages themselves are never compared. The release time is
``sent_at + delay``: the time the message already spent in real transport counts towards its
emulated delay, so the emulated latency is a target, not an addition on top of zenoh's. With
``network.reorder = False`` a link's release time is at least the previous one on that link, so
each link delivers in the order messages were offered (zenoh keeps a publisher's order, so that
is send order).

Time is always an argument (``now``, seconds, on the same clock as ``sent_at``); nothing here
reads a clock or imports zenoh, so the multi-process emulator and a simulated-clock backend run
the same code.

Randomness: each link (receiver, sender) has two ``np.random.Generator`` streams, one for loss
and one for delay, made lazily from ``SeedSequence(seed, spawn_key=(robot_id, sender, 0))`` and
``(robot_id, sender, 1)``. In a multi-process run the interleaving of messages from different
senders is a scheduling accident; with streams per link, a link's trace of losses and delays
depends only on the seed and on that link's own messages, not on that interleaving, nor on how
many other robots there are. The delay is drawn for every message the topology admits, lost or
not, before the loss decision, so what lines up across the cells of a sweep is:

* the delay drawn for a link's k-th admitted message is the same whatever the loss setting
  (model and probability), so a loss sweep compares the same delays, only some of them unused;
* the loss draw of a link's k-th admitted message is the same whatever the delay setting, and
  with Bernoulli loss the messages lost at p are among those lost at any p' > p (the k-th is lost
  iff its uniform is below p).

"The k-th admitted message" is the same message in two cells only as long as the topology admits
the same messages in both; with a range limit the robots' paths, and so the admitted messages,
part as soon as the cells differ. A draw that cannot change anything is not made: a loss model
that never drops (``lossless``) draws nothing, nor does a constant delay. A link with neither
never creates a generator, which keeps a receiver of a large swarm on an ideal link cheap.

Under ``knn`` the topology is a robot's own choice among the poses it has taken in, not a radio:
the decision is made when a message is released (it has crossed the channel, loss and delay),
ranking the sender's position in that message against the latest released position of every
other robot. A robot ranks only by what it actually received: a lost message, or one still in
the delay queue, tells it nothing. Such a refusal counts as ``dropped_range`` at release, and a
lost message under ``knn`` is counted as lost whatever its rank.

A driver that has every robot's pose at once (the simulator) may skip the per-message calls:
:meth:`Receiver.out_of_range` counts poses it found out of range with a vectorised test, and on
a :attr:`Receiver.deterministic` receiver the driver may hold a tick's admitted poses itself
and release them at their send time plus the fixed delay, telling the receiver only how many
(:meth:`Receiver.handed_over`, :meth:`Receiver.released_handed`). Counters and release times
are exactly those of the per-message path (delay sums are kept in integer nanoseconds so that
many messages counted at once add what they would one by one).

Out-of-order deliveries (possible with jitter and ``reorder = True``) are delivered anyway and
counted as ``reordered``: the consumer keeps the newest pose per sender by ``seq``, so an old pose
arriving late is harmless there, and dropping it here would hide how often the network reorders.
"""

from __future__ import annotations

import heapq
import itertools
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Literal

import numpy as np

from swarm_emulator.netmodel.settings import NetworkConfig
from swarm_emulator.netmodel.wire import FEW, finite
from swarm_emulator.netmodel.delay import Constant, delay_from_config
from swarm_emulator.netmodel.loss import LossModel, loss_from_config
from swarm_emulator.netmodel.topology import (KNearest, Point, admit_matrix, admits_all, distance,
                                              topology_from_config)

Decision = Literal["self", "range", "loss", "queued"]


@dataclass(frozen=True, slots=True)
class Delivered:
    """A pose released to the control loop."""

    sender: int
    seq: int
    sent_at: float
    position: tuple[float, float]
    release_time: float
    offered_at: float = -math.inf  # when it reached the receiver (the ``now`` of its offer)


@dataclass(slots=True)
class _Link:
    loss: LossModel
    loss_rng: np.random.Generator | None = None  # made on the first draw
    delay_rng: np.random.Generator | None = None
    last_release: float = -math.inf  # for reorder = False
    known_seq: int = -1  # newest seq released, guards ``known`` against late old poses (knn)
    released_seq: int = -1  # newest seq delivered, for the ``reordered`` count


class Receiver:
    """The network model as seen by robot ``robot_id``: topology, loss, delay queue, counters."""

    def __init__(self, robot_id: int, n_robots: int, seed: int, net: NetworkConfig) -> None:
        if not 0 <= robot_id < n_robots:
            raise ValueError(f"robot id {robot_id} outside [0, {n_robots})")
        self.robot_id = robot_id
        self.n_robots = n_robots
        self.seed = seed
        self.net = net
        self._topology = topology_from_config(net)
        self._knn = isinstance(self._topology, KNearest)
        self._everyone = admits_all(self._topology)
        self._new_loss = loss_from_config(net)
        self._lossless = self._new_loss().lossless
        self._delay = delay_from_config(net)
        self.fixed_delay = self._delay.latency if isinstance(self._delay, Constant) else None
        # No loss, one fixed delay and a topology that needs no ranking: every admitted message
        # is released at sent_at + latency, so a driver may hold them itself (handed_over).
        self.deterministic = self._lossless and self.fixed_delay is not None and not self._knn
        # Whether delays are measured. A relay that runs this model for a robot
        # (netmodel.relay) clears it: the robot measures its delays itself, to the availability
        # the relay tells it; a robot clears it until its start (agent.logic).
        self.measured = True
        self._links: dict[int, _Link] = {}
        self._heap: list[tuple[float, int, Delivered]] = []
        self._tiebreak = itertools.count()
        self._batched = 0  # messages handed over and not released yet (handed_over)
        # Latest released position of each sender, and when; kept only for k-nearest, the one
        # topology that reads it. A robot not heard for staleness_s stops competing for the k
        # slots (a crashed robot must not hold one forever); pruning runs every staleness_s / 8
        # of ``now`` rather than on every message, which would add O(n) per message.
        self._known: dict[int, tuple[float, float]] = {}
        self._heard: dict[int, float] = {}
        self._prune_every = net.staleness_s / 8
        self._next_prune = -math.inf
        self._received = self._delivered = self._dropped_loss = self._dropped_range = 0
        self._decided_queued = 0  # held for this robot by a deciding relay (take_decided)
        self._decided_delivered: int | None = None  # ... and delivered by it (None: no relay)
        self._reordered = 0
        self._delay_n = 0
        # Delay sums in integer nanoseconds: exact, so they do not depend on the order or the
        # grouping of the additions, and a batch adds exactly what its messages one by one would.
        self._delay_sum_ns = self._delay_sumsq_ns = 0
        self._delay_min, self._delay_max = math.inf, -math.inf
        self._hist: dict[str, int] = {}  # HIST_PREFIX + bin -> count of measured delays

    def _link(self, sender: int) -> _Link:
        link = self._links.get(sender)
        if link is None:
            link = self._links[sender] = _Link(self._new_loss())
        return link

    def _stream(self, sender: int, which: int) -> np.random.Generator:
        """Link ``sender``'s loss (0) or delay (1) stream."""
        seq = np.random.SeedSequence(self.seed, spawn_key=(self.robot_id, sender, which))
        return np.random.default_rng(seq)

    def offer(self, sender: int, seq: int, sent_at: float, sender_pos: Point, own_pos: Point,
              now: float) -> Decision:
        """Decide the fate of one heard pose: "self", "range", "loss" or "queued" (under knn the
        rank is decided at release, so never "range" here)."""
        if sender == self.robot_id:
            return "self"
        if not 0 <= sender < self.n_robots:
            raise ValueError(f"sender id {sender} outside [0, {self.n_robots})")
        self._received += 1
        pos = (float(sender_pos[0]), float(sender_pos[1]))
        if not self._knn and not self._topology.admits(self.robot_id, sender, own_pos, pos, {}):
            self._dropped_range += 1
            return "range"
        return self._admitted(sender, seq, sent_at, pos, own_pos, now)

    def _admitted(self, sender: int, seq: int, sent_at: float, pos: Point, own_pos: Point,
                  now: float) -> Decision:
        """Loss and delay for a pose the topology admitted (or that knn ranks at release)."""
        link = self._link(sender)
        # The delay first, lost or not, so that delay draws line up across loss settings.
        if self.fixed_delay is not None:
            delay = self.fixed_delay
        else:
            if link.delay_rng is None:
                link.delay_rng = self._stream(sender, 1)
            delay = self._delay.sample(link.delay_rng)
        if not self._lossless:
            if link.loss_rng is None:
                link.loss_rng = self._stream(sender, 0)
            if link.loss.drops(link.loss_rng, distance(own_pos, pos)):
                self._dropped_loss += 1
                return "loss"
        release = sent_at + delay
        if not self.net.reorder:
            release = max(release, link.last_release)
            link.last_release = release
        msg = Delivered(sender, seq, sent_at, pos, release, now)
        heapq.heappush(self._heap, (release, next(self._tiebreak), msg))
        return "queued"

    def out_of_range(self, count: int) -> None:
        """Count ``count`` heard poses the caller found out of range itself (a vectorised range
        test over the whole swarm): what ``count`` offers answered "range" would have counted,
        with no draw, as an out-of-range offer makes none."""
        self._received += count
        self._dropped_range += count

    def offer_batch(self, senders: np.ndarray, seqs: np.ndarray, sent_at: np.ndarray,
                    positions: np.ndarray, own_pos: Point, now: float | np.ndarray,
                    admits: np.ndarray | None = None) -> None:
        """:meth:`offer` for many poses at once (a relay's, ``netmodel.relay``), offered at
        ``now`` (one time, or one per pose): this robot's own pose is skipped, the range is
        decided in one vectorised test, and each admitted pose goes on through the loss and
        delay of :meth:`offer`, in order. Senders must be distinct. ``admits``: this receiver's
        row of :func:`~netmodel.topology.admit_matrix` for these senders, when the caller has
        decided the range of many receivers in one matrix (it is the same test)."""
        now = np.broadcast_to(np.asarray(now, float), senders.shape)
        mine = senders == self.robot_id
        if mine.any():
            keep = ~mine
            senders, seqs, sent_at, positions, now = (senders[keep], seqs[keep], sent_at[keep],
                                                      positions[keep], now[keep])
            admits = None if admits is None else admits[keep]
        if len(senders) and (senders.min() < 0 or senders.max() >= self.n_robots):
            raise ValueError(f"sender ids outside [0, {self.n_robots})")
        self._received += len(senders)
        # knn ranks at release, so only a range (or a graph) is decided here
        if not (self._knn or self._everyone):
            if admits is None:
                admits = admit_matrix(self._topology, np.array([self.robot_id]), senders,
                                      np.asarray(own_pos, float).reshape(1, 2), positions)[0]
            if not admits.all():
                self._dropped_range += int(len(senders) - admits.sum())
                senders, seqs, sent_at, positions, now = (senders[admits], seqs[admits], sent_at[admits],
                                                          positions[admits], now[admits])
        for j in range(len(senders)):
            self._admitted(int(senders[j]), int(seqs[j]), float(sent_at[j]),
                           (float(positions[j, 0]), float(positions[j, 1])), own_pos, float(now[j]))

    def handed_over(self, admitted: int, out_of_range: int) -> None:
        """Count the poses of one tick a driver handed to this :attr:`deterministic` receiver
        and keeps itself (the simulator's swarm, ``agent.logic.take_handed_over``): ``admitted``
        by the topology, to be released at their send time + :attr:`fixed_delay`, and
        ``out_of_range``; the counts as many :meth:`offer` calls would give."""
        if not self.deterministic:
            raise ValueError("handed_over needs a deterministic receiver (no loss, a fixed delay, "
                             "no knn)")
        self._received += admitted + out_of_range
        self._dropped_range += out_of_range
        self._batched += admitted

    def released_handed(self, count: int, delay: float) -> None:
        """``count`` poses of :meth:`handed_over` released, each measured ``delay`` seconds
        after it was sent, as :meth:`release` counts them."""
        if count:
            self._batched -= count
            self._delivered += count
            if self.measured:
                self._count_delay(delay, count)

    def link_counts(self) -> tuple[int, int, int, int, int, int]:
        """received, dropped_loss, dropped_range, reordered, queued and delivered: what a
        deciding relay (``netmodel.relay``) tells the robot it decides for, which counts its
        own deliveries and delays (:meth:`take_decided`)."""
        return (self._received, self._dropped_loss, self._dropped_range, self._reordered,
                len(self._heap) + self._batched, self._delivered)

    def take_decided(self, sent_at: np.ndarray, available: np.ndarray, arrived: float,
                     tick: float, counts: tuple[int, ...], taken: float) -> None:
        """The robot's end of a relay that runs this robot's network model for it: count the
        poses of one of its messages delivered, and their delays, and take its
        :meth:`link_counts` as this receiver's (the newest message's are the newest; a stray
        one's last until the relay's next). What the relay delivered and the robot did not
        take in (a message lost on the way, entries the robot refused) is ``undelivered``.

        ``available``: when the relay's model made each pose available; ``tick``: the robot's
        tick the message was put for; ``taken``: when the robot took it in. The robot uses a
        pose at its ticks only, so a pose of a message that arrived by its tick served that tick
        as well as one that arrived at its availability: each counts from its availability. A message that came after its tick reached the control
        loop that much later: the robot waited for it, or ticked without it and took it in at
        a later tick, so each of its poses counts from its availability plus the time from the
        tick to when it was taken in. (Not to its arrival: a pose the relay held for the tick
        waited for the robot's sampling, as it would have in the robot's own queue.)"""
        if self.measured:
            # the time from the tick to the control loop, for a message that came after it
            late = 0.0 if arrived <= tick else taken - tick
            if type(sent_at) is tuple:  # a few, in Python scalars (wire.FewDeliveries)
                d = [a - x for a, x in zip(available, sent_at)]
                self._count_few_delays([v + late for v in d] if late else d)
            else:
                d = available - sent_at
                self._count_delays(d + late if late else d)
        self._delivered += len(sent_at)
        (self._received, self._dropped_loss, self._dropped_range, self._reordered,
         self._decided_queued, self._decided_delivered) = counts

    def _count_delay(self, d: float, k: int = 1) -> None:
        """Record ``k`` measured delays of ``d`` seconds."""
        known = _DELAY_KEYS.get(d)
        if known is None:
            if len(_DELAY_KEYS) >= 4096:
                _DELAY_KEYS.clear()
            ns = round(d * 1e9) if math.isfinite(d) else d  # release(inf) in tests: the sums go inf
            known = _DELAY_KEYS[d] = ns, f"{HIST_PREFIX}{delay_bin(d)}"
        ns, key = known
        self._delay_n += k
        self._delay_sum_ns += k * ns
        self._delay_sumsq_ns += k * ns * ns
        self._delay_min = min(self._delay_min, d)
        self._delay_max = max(self._delay_max, d)
        self._hist[key] = self._hist.get(key, 0) + k

    def _count_delays(self, d: np.ndarray) -> None:
        """Record the measured delays ``d`` (seconds), as many :meth:`_count_delay` calls would."""
        if not len(d):
            return
        if len(d) <= FEW and finite(d):  # a relayed robot's message: in scalars (wire.FEW)
            self._count_few_delays(d.tolist())
            return
        ns = np.round(d * 1e9).astype(np.int64)
        self._delay_n += len(ns)
        self._delay_sum_ns += int(ns.sum())
        # squares in int64 while their sum fits (20 delays of 2.9 s do not: it wrapped), else in
        # Python's exact ints
        big = int(np.abs(ns).max())
        self._delay_sumsq_ns += int((ns * ns).sum()) if big * big * len(ns) < 2 ** 63 \
            else sum(x * x for x in ns.tolist())
        self._delay_min = min(self._delay_min, float(d.min()))
        self._delay_max = max(self._delay_max, float(d.max()))
        bins, counts = np.unique(delay_bins(d), return_counts=True)
        for b, c in zip(bins.tolist(), counts.tolist()):
            key = f"{HIST_PREFIX}{b}"
            self._hist[key] = self._hist.get(key, 0) + c

    def _count_few_delays(self, xs: list[float]) -> None:
        """:meth:`_count_delays` of a few finite delays, in Python scalars."""
        if not xs:
            return
        hist, total, squares = self._hist, self._delay_sum_ns, self._delay_sumsq_ns
        for x in xs:
            ns = round(x * 1e9)
            total += ns
            squares += ns * ns
            ms = x * 1e3  # delay_bin's first range, inline: the usual delay
            key = _FINE_KEYS[int(ms // _FINE_MS)] if 0.0 <= ms < _FINE_END_MS \
                else f"{HIST_PREFIX}{delay_bin(x)}"
            hist[key] = hist.get(key, 0) + 1
        self._delay_sum_ns, self._delay_sumsq_ns = total, squares
        self._delay_n += len(xs)
        self._delay_min = min(self._delay_min, *xs)
        self._delay_max = max(self._delay_max, *xs)

    def _rank(self, due: list[Delivered], own_pos: Point | None, now: float) -> list[Delivered]:
        """knn: learn the released positions, then keep the messages whose sender is among the
        k nearest by them (the sender ranked by the position in its own message)."""
        if own_pos is None:
            raise ValueError("release: knn ranks by the receiver's own position, pass own_pos")
        for msg in due:
            link = self._links[msg.sender]
            if msg.seq > link.known_seq:
                link.known_seq = msg.seq
                self._known[msg.sender] = msg.position
                self._heard[msg.sender] = now
        if now >= self._next_prune:
            self._next_prune = now + self._prune_every
            for j in [j for j, t in self._heard.items() if now - t > self.net.staleness_s]:
                del self._known[j], self._heard[j]
        kept = [m for m in due
                if self._topology.admits(self.robot_id, m.sender, own_pos, m.position, self._known)]
        self._dropped_range += len(due) - len(kept)
        return kept

    def held(self) -> int:
        """How many offered poses wait in the delay queue."""
        return len(self._heap)

    def held_keys(self) -> set[tuple[int, int]]:
        """The (sender, seq) of every pose waiting in the delay queue: what a caller keeping
        something per queued pose (a robot, their messages) may still see released."""
        return {(d.sender, d.seq) for _, _, d in self._heap}

    def release(self, now: float, own_pos: Point | None = None) -> list[Delivered]:
        """Pop every message due by ``now``, in release order, and record its measured delay
        (``own_pos``, the receiver's true position, is needed under knn, which ranks then).

        The measured delay is ``now - sent_at``: what the control loop actually sees, including
        the granularity of its polling, not the sampled target. Poses handed over
        (:meth:`handed_over`) are released by their driver (:meth:`released_handed`).
        """
        heap = self._heap
        if not heap or heap[0][0] > now:  # nothing due (a handed-over receiver's every tick)
            return []
        due: list[Delivered] = []
        while heap and heap[0][0] <= now:
            due.append(heapq.heappop(heap)[2])
        if self._knn and due:
            due = self._rank(due, own_pos, now)
        for msg in due:
            link = self._links[msg.sender]
            if msg.seq <= link.released_seq:
                self._reordered += 1
            else:
                link.released_seq = msg.seq
            if self.measured:
                self._count_delay(now - msg.sent_at)
        self._delivered += len(due)
        return due

    def next_release(self) -> float | None:
        """Release time of the earliest queued message (for an event-driven clock), or None
        (poses handed over are the driver's to release)."""
        return self._heap[0][0] if self._heap else None

    def sampled(self) -> tuple[int, int, int, int, float, float, dict[str, int]]:
        """What a supervisor's sample reads of :meth:`counters` (delivered, dropped_loss,
        dropped_range, delay_n, delay_sum, delay_sumsq and the delay histogram), the same
        values, without building the dict (the simulator merges 1000 robots' each sample)."""
        return (self._delivered, self._dropped_loss, self._dropped_range, self._delay_n,
                self._delay_sum_ns / 1e9, self._delay_sumsq_ns / 1e18, self._hist)

    def counters(self) -> dict[str, int | float]:
        """Counts since creation; received == delivered + dropped_loss + dropped_range + queued
        (+ ``undelivered``, for a robot whose relay decides: :meth:`take_decided`).

        ``delay_min`` and ``delay_max`` are 0.0 while ``delay_n`` is 0 (finite, so the dict
        survives JSON and the wire format); aggregate with :func:`merge_counters`.
        """
        empty = self._delay_n == 0
        return {
            "received": self._received,
            "delivered": self._delivered,
            "dropped_loss": self._dropped_loss,
            "dropped_range": self._dropped_range,
            "queued": len(self._heap) + self._batched + self._decided_queued,
            "reordered": self._reordered,
            "delay_n": self._delay_n,
            "delay_sum": self._delay_sum_ns / 1e9,
            "delay_sumsq": self._delay_sumsq_ns / 1e18,
            "delay_min": 0.0 if empty else self._delay_min,
            "delay_max": 0.0 if empty else self._delay_max,
            **self._hist,
            **({} if self._decided_delivered is None else
               {"undelivered": max(0, self._decided_delivered - self._delivered)}),
        }


def _has_extremes(c: Mapping[str, int | float]) -> bool:
    """Whether counters ``c`` hold measured delays and their extremes (a robot's always do; what
    another sends may not)."""
    return c.get("delay_n", 0) > 0 and "delay_min" in c and "delay_max" in c


def merge_counters(parts: Iterable[Mapping[str, int | float]]) -> dict[str, int | float]:
    """Combine several receivers' counters: sums, except min/max over non-empty parts."""
    out: dict[str, int | float] = {}
    lows, highs = [], []
    for c in parts:
        for k, v in c.items():
            if k not in ("delay_min", "delay_max"):
                out[k] = out.get(k, 0) + v
        if _has_extremes(c):
            lows.append(c["delay_min"])
            highs.append(c["delay_max"])
    out["delay_min"] = min(lows, default=0.0)
    out["delay_max"] = max(highs, default=0.0)
    return out


class Merged:
    """:func:`merge_counters` of the latest counters of each of many parts (a run's robots),
    kept as parts are replaced: the integer counters by difference, the others (a few floats)
    and min/max merged afresh in the parts' order, so :meth:`totals` equals
    ``merge_counters(parts.values())`` to the bit (tested). A supervisor that merged a hundred
    robots' counters (each with its delay histogram's bins) at every sample was there in 15 % of
    py-spy's samples of it (100 robots); this costs the counters that changed."""

    def __init__(self):
        self.parts: dict[object, Mapping[str, int | float]] = {}
        self._ints: dict[str, int] = {}  # sums of the integer values
        self._holders: dict[str, int] = {}  # how many parts hold each key
        self._floaty: set[str] = set()  # keys some part gave a non-integer: summed afresh

    def __setitem__(self, part: object, counters: Mapping[str, int | float]) -> None:
        old = self.parts.get(part, {})
        ints, holders = self._ints, self._holders
        for k, v in old.items():
            holders[k] -= 1
            if type(v) is int:
                ints[k] -= v
        for k, v in counters.items():
            holders[k] = holders.get(k, 0) + 1
            if type(v) is int:
                ints[k] = ints.get(k, 0) + v
            elif k not in ("delay_min", "delay_max"):
                self._floaty.add(k)
        self.parts[part] = counters  # a part replaced keeps its place: the floats' order

    def update(self, part: object, changed: dict[str, int | float]) -> None:
        """Replace those of a part's counters that ``changed`` holds (its others are as they
        were): costs the changed ones, where :meth:`__setitem__` costs them all. The part's
        counters are updated in place. A part not held yet is left out until its counters come
        whole: a robot whose first report was lost (the supervisor keeps a ring of reports)
        would otherwise be held with only some of them."""
        old = self.parts.get(part)
        if old is None:
            return
        ints, holders = self._ints, self._holders
        for k, v in changed.items():
            if k in old:
                if type(old[k]) is int:
                    ints[k] -= old[k]
            else:
                holders[k] = holders.get(k, 0) + 1
            if type(v) is int:
                ints[k] = ints.get(k, 0) + v
            elif k not in ("delay_min", "delay_max"):
                self._floaty.add(k)
            old[k] = v

    def totals(self) -> dict[str, int | float]:
        out: dict[str, int | float] = {k: v for k, v in self._ints.items()
                                       if self._holders[k] and k not in self._floaty
                                       and k not in ("delay_min", "delay_max")}
        for k in self._floaty:
            if self._holders.get(k):
                total = 0
                for c in self.parts.values():
                    if k in c:
                        total = total + c[k]
                out[k] = total
        busy = [c for c in self.parts.values() if _has_extremes(c)]
        out["delay_min"] = min((c["delay_min"] for c in busy), default=0.0)
        out["delay_max"] = max((c["delay_max"] for c in busy), default=0.0)
        return out


# A delay (seconds) -> its nanoseconds and histogram key: every receiver of a simulated swarm
# measures the same few delays tick after tick (NaN is never found, so never kept twice).
_DELAY_KEYS: dict[float, tuple[int | float, str]] = {}

# Measured delays are also counted in fixed bins, one counter per occupied bin, so that
# percentiles survive the summing of counters over robots: 0.1 ms bins below 100 ms, 1 ms bins
# below 1 s, 10 ms bins up to 60 s (a pose further from the receiver's clock is refused).
HIST_PREFIX = "dh"
_EDGES_MS = ((0.0, 0.1, 1000), (100.0, 1.0, 900), (1000.0, 10.0, 5900))  # start, width, bins


_FINE_MS, _FINE_END_MS = _EDGES_MS[0][1], _EDGES_MS[0][0] + _EDGES_MS[0][1] * _EDGES_MS[0][2]
_FINE_KEYS = [f"{HIST_PREFIX}{b}" for b in range(_EDGES_MS[0][2])]  # the first range's counters


def delay_bin(seconds: float) -> int:
    """The histogram bin of a measured delay (negative ones, from clock offsets, in bin 0)."""
    ms, first = max(0.0, seconds * 1e3), 0
    for start, width, count in _EDGES_MS:
        if ms < start + width * count:
            return first + int((ms - start) // width)
        first += count
    return first - 1  # beyond the last edge: the last bin


def delay_bins(seconds: np.ndarray) -> np.ndarray:
    """:func:`delay_bin` of every delay in ``seconds``."""
    ms = np.maximum(0.0, seconds * 1e3)
    if ms.max(initial=0.0) < _EDGES_MS[1][0]:  # all in the first, finest range: one division
        return (ms // _EDGES_MS[0][1]).astype(np.int64)
    out = np.full(len(ms), sum(count for _, _, count in _EDGES_MS) - 1)
    first = 0
    done = np.zeros(len(ms), dtype=bool)
    for start, width, count in _EDGES_MS:
        here = ~done & (ms < start + width * count)
        out[here] = first + ((ms[here] - start) // width).astype(np.int64)
        done |= here
        first += count
    return out


def _bin_middle(k: int) -> float:
    """The middle of bin ``k``, in seconds."""
    for start, width, count in _EDGES_MS:
        if k < count:
            return (start + (k + 0.5) * width) / 1e3
        k -= count
    raise ValueError("not a delay bin")


def delay_percentile(c: Mapping[str, int | float], q: float) -> float:
    """The ``q``-quantile (0 < q <= 1) of the measured delays in counters ``c`` (merged or not),
    to within half a bin; NaN when there are none."""
    return delay_percentiles(c, (q,))[0]


# a counter's name -> its histogram bin, -1 for any other counter (names are few: the bins and
# the counters of netmodel and agent; a supervisor reads them all at every sample)
_BIN_OF_NAME: dict[str, int] = {}


def _bin_of(name: str) -> int:
    tail = name[len(HIST_PREFIX):]
    if len(_BIN_OF_NAME) >= 16384:
        _BIN_OF_NAME.clear()
    # isascii: "dh²" is digits to isdigit() and not to int(), and the names come from robots
    digits = name.startswith(HIST_PREFIX) and tail.isascii() and tail.isdigit()
    b = _BIN_OF_NAME[name] = int(tail) if digits else -1
    return b


def delay_percentiles(c: Mapping[str, int | float], qs: Iterable[float]) -> list[float]:
    """:func:`delay_percentile` of each of ``qs``, from one pass over the histogram's bins."""
    known = _BIN_OF_NAME
    bins = []
    for k, v in c.items():
        b = known.get(k)
        if b is None:
            b = _bin_of(k)
        if b >= 0:
            bins.append((b, v))
    bins.sort()
    total = sum(v for _, v in bins)
    if total == 0:
        return [math.nan for _ in qs]
    out = []
    for q in qs:
        seen, found = 0, bins[-1][0]
        for k, v in bins:
            seen += v
            if seen >= q * total:
                found = k
                break
        out.append(_bin_middle(found))
    return out


def delay_mean_std(c: Mapping[str, int | float]) -> tuple[float, float]:
    """Mean and (population) standard deviation of the measured delays; NaN when there are none."""
    n = c.get("delay_n", 0)
    if n == 0:
        return math.nan, math.nan
    mean = c.get("delay_sum", 0.0) / n  # (absent: counters no robot sends, test_netmodel)
    return mean, math.sqrt(max(0.0, c.get("delay_sumsq", 0.0) / n - mean * mean))
