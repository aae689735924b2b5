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

Randomness: one ``np.random.Generator`` per link (receiver, sender), made lazily from
``SeedSequence(seed, spawn_key=(robot_id, sender))``. In a multi-process run the interleaving of
messages from different senders is a scheduling accident; with one stream per link, a link's
trace of losses and delays depends only on the seed and on that link's own messages, not on that
interleaving, nor on how many other robots there are. Loss and delay draws of a link come from
its one generator.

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
from swarm_emulator.netmodel.delay import delay_from_config
from swarm_emulator.netmodel.loss import LossModel, loss_from_config
from swarm_emulator.netmodel.topology import KNearest, Point, distance, topology_from_config

Decision = Literal["self", "range", "loss", "queued"]


@dataclass(frozen=True, slots=True)
class Delivered:
    """A pose released to the control loop."""

    sender: int
    seq: int
    sent_at: float
    position: tuple[float, float]
    release_time: float


@dataclass(slots=True)
class _Link:
    rng: np.random.Generator
    loss: LossModel
    last_release: float = -math.inf  # for reorder = False
    offered_seq: int = -1  # newest seq offered, guards ``known`` against late old poses
    released_seq: int = -1  # newest seq released, for the ``reordered`` count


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
        self._new_loss = loss_from_config(net)
        self._delay = delay_from_config(net)
        self._links: dict[int, _Link] = {}
        self._heap: list[tuple[float, int, Delivered]] = []
        self._tiebreak = itertools.count()
        # Latest position heard from each sender, and when; kept only for k-nearest, the one
        # topology that reads it. A robot not heard for staleness_s stops competing for the k
        # slots (a crashed robot must not hold one forever); pruning runs every staleness_s / 8
        # of ``now`` rather than on every message, which would add O(n) per message.
        self._known: dict[int, tuple[float, float]] = {}
        self._heard: dict[int, float] = {}
        self._prune_every = net.staleness_s / 8
        self._next_prune = -math.inf
        self._received = self._delivered = self._dropped_loss = self._dropped_range = 0
        self._reordered = 0
        self._delay_n = 0
        self._delay_sum = self._delay_sumsq = 0.0
        self._delay_min, self._delay_max = math.inf, -math.inf
        self._hist: dict[str, int] = {}  # HIST_PREFIX + bin -> count of measured delays

    def _link(self, sender: int) -> _Link:
        link = self._links.get(sender)
        if link is None:
            seq = np.random.SeedSequence(self.seed, spawn_key=(self.robot_id, sender))
            link = self._links[sender] = _Link(np.random.default_rng(seq), self._new_loss())
        return link

    def _remember(self, sender: int, seq: int, pos: tuple[float, float], link: _Link,
                  now: float) -> None:
        if seq > link.offered_seq:
            link.offered_seq = seq
            self._known[sender] = pos
            self._heard[sender] = now
        if now >= self._next_prune:
            self._next_prune = now + self._prune_every
            for j in [j for j, t in self._heard.items() if now - t > self.net.staleness_s]:
                del self._known[j], self._heard[j]

    def offer(self, sender: int, seq: int, sent_at: float, sender_pos: Point, own_pos: Point,
              now: float) -> Decision:
        """Decide the fate of one heard pose: "self", "range", "loss" or "queued"."""
        if sender == self.robot_id:
            return "self"
        if not 0 <= sender < self.n_robots:
            raise ValueError(f"sender id {sender} outside [0, {self.n_robots})")
        self._received += 1
        pos = (float(sender_pos[0]), float(sender_pos[1]))
        link = self._link(sender)
        if isinstance(self._topology, KNearest):
            self._remember(sender, seq, pos, link, now)
        if not self._topology.admits(self.robot_id, sender, own_pos, pos, self._known):
            self._dropped_range += 1
            return "range"
        if link.loss.drops(link.rng, distance(own_pos, pos)):
            self._dropped_loss += 1
            return "loss"
        release = sent_at + self._delay.sample(link.rng)
        if not self.net.reorder:
            release = max(release, link.last_release)
            link.last_release = release
        msg = Delivered(sender, seq, sent_at, pos, release)
        heapq.heappush(self._heap, (release, next(self._tiebreak), msg))
        return "queued"

    def release(self, now: float) -> list[Delivered]:
        """Pop every message due by ``now``, in release order, and record its measured delay.

        The measured delay is ``now - sent_at``: what the control loop actually sees, including
        the granularity of its polling, not the sampled target.
        """
        out: list[Delivered] = []
        heap = self._heap
        while heap and heap[0][0] <= now:
            msg = heapq.heappop(heap)[2]
            link = self._links[msg.sender]
            if msg.seq <= link.released_seq:
                self._reordered += 1
            else:
                link.released_seq = msg.seq
            d = now - msg.sent_at
            self._delay_n += 1
            self._delay_sum += d
            self._delay_sumsq += d * d
            self._delay_min = min(self._delay_min, d)
            self._delay_max = max(self._delay_max, d)
            key = f"{HIST_PREFIX}{delay_bin(d)}"
            self._hist[key] = self._hist.get(key, 0) + 1
            out.append(msg)
        self._delivered += len(out)
        return out

    def next_release(self) -> float | None:
        """Release time of the earliest queued message (for an event-driven clock), or None."""
        return self._heap[0][0] if self._heap else None

    def counters(self) -> dict[str, int | float]:
        """Counts since creation; received == delivered + dropped_loss + dropped_range + queued.

        ``delay_min`` and ``delay_max`` are 0.0 while ``delay_n`` is 0 (finite, so the dict
        survives JSON and the wire format); aggregate with :func:`merge_counters`.
        """
        empty = self._delay_n == 0
        return {
            "received": self._received,
            "delivered": self._delivered,
            "dropped_loss": self._dropped_loss,
            "dropped_range": self._dropped_range,
            "queued": len(self._heap),
            "reordered": self._reordered,
            "delay_n": self._delay_n,
            "delay_sum": self._delay_sum,
            "delay_sumsq": self._delay_sumsq,
            "delay_min": 0.0 if empty else self._delay_min,
            "delay_max": 0.0 if empty else self._delay_max,
            **self._hist,
        }


def merge_counters(parts: Iterable[Mapping[str, int | float]]) -> dict[str, int | float]:
    """Combine several receivers' counters: sums, except min/max over non-empty parts."""
    out: dict[str, int | float] = {}
    lows, highs = [], []
    for c in parts:
        for k, v in c.items():
            if k not in ("delay_min", "delay_max"):
                out[k] = out.get(k, 0) + v
        if c.get("delay_n", 0) > 0:
            lows.append(c["delay_min"])
            highs.append(c["delay_max"])
    out["delay_min"] = min(lows, default=0.0)
    out["delay_max"] = max(highs, default=0.0)
    return out


# Measured delays are also counted in fixed bins, one counter per occupied bin, so that
# percentiles survive the summing of counters over robots: 0.1 ms bins below 100 ms, 1 ms bins
# below 1 s, 10 ms bins up to 60 s (a pose further from the receiver's clock is refused).
HIST_PREFIX = "dh"
_EDGES_MS = ((0.0, 0.1, 1000), (100.0, 1.0, 900), (1000.0, 10.0, 5900))  # start, width, bins


def delay_bin(seconds: float) -> int:
    """The histogram bin of a measured delay (negative ones, from clock offsets, in bin 0)."""
    ms, first = max(0.0, seconds * 1e3), 0
    for start, width, count in _EDGES_MS:
        if ms < start + width * count:
            return first + int((ms - start) // width)
        first += count
    return first - 1  # beyond the last edge: the last bin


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
    bins = sorted((int(k[len(HIST_PREFIX):]), v) for k, v in c.items()
                  if k.startswith(HIST_PREFIX) and k[len(HIST_PREFIX):].isdigit())
    total = sum(v for _, v in bins)
    if total == 0:
        return math.nan
    seen = 0
    for k, v in bins:
        seen += v
        if seen >= q * total:
            return _bin_middle(k)
    return _bin_middle(bins[-1][0])


def delay_mean_std(c: Mapping[str, int | float]) -> tuple[float, float]:
    """Mean and (population) standard deviation of the measured delays; NaN when there are none."""
    n = c.get("delay_n", 0)
    if n == 0:
        return math.nan, math.nan
    mean = c["delay_sum"] / n
    return mean, math.sqrt(max(0.0, c["delay_sumsq"] / n - mean * mean))
