"""Who can hear whom: the topology part of the emulated network.

Zenoh delivers every pose to every subscriber, so the topology is applied on the receiving side:
for each message it hears, a robot asks its topology whether the sender is a neighbour. Each
topology is one small class with a single method, ``admits``, so a new one (a shadowing map, a
time-varying graph) is a drop-in replacement.

The method gets everything a topology might need and nothing more:

* the receiver's own *true* position (it knows where it is),
* the sender's position *as carried in the message* (that is what a radio range would act on,
  and it is all a real receiver could know about the sender),
* ``known``: the latest position the receiver has taken in from every sender (released by its
  network model: neither lost nor still delayed), used by k-nearest to rank the candidates. Only
  the receiver's knowledge is used, never ground truth, so k-nearest behaves as a real robot's
  logical neighbour selection would, stale beliefs included.

Positions are any indexable pair of floats (``np.ndarray`` of shape (2,) or a tuple); distances
use :func:`math.hypot`, which for two coordinates is much cheaper than a numpy call.

:func:`admit_matrix` takes the same decisions for a whole swarm at once (a driver that holds
every pose, the simulator), with exactly the per-message answers.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from swarm_emulator.netmodel.settings import NetworkConfig

Point = np.ndarray | Sequence[float]


def distance(a: Point, b: Point) -> float:
    """Euclidean distance between two 2-D points."""
    return math.hypot(float(a[0]) - float(b[0]), float(a[1]) - float(b[1]))


class Topology(Protocol):
    def admits(self, receiver: int, sender: int, receiver_pos: Point, sender_pos: Point,
               known: Mapping[int, Point]) -> bool: ...


@dataclass(frozen=True, slots=True)
class Full:
    """Everyone hears everyone."""

    def admits(self, receiver: int, sender: int, receiver_pos: Point, sender_pos: Point,
               known: Mapping[int, Point]) -> bool:
        return True


@dataclass(frozen=True, slots=True)
class Disk:
    """A disk of radius ``range`` around the receiver (inclusive); ``None`` means unlimited.

    The distance is between the position carried in the message and the receiver's own true
    position, i.e. where the sender *was* when it sent, which is what a radio would see.
    """

    range: float | None = None

    def admits(self, receiver: int, sender: int, receiver_pos: Point, sender_pos: Point,
               known: Mapping[int, Point]) -> bool:
        return self.range is None or distance(receiver_pos, sender_pos) <= self.range


@dataclass(frozen=True, slots=True)
class KNearest:
    """The sender is among the ``k`` robots nearest to the receiver, ties broken by lower id.

    Candidates are the robots in ``known`` (the receiver excluded), with the sender's entry
    replaced by the position in the message at hand, so the decision never lags the message it
    is about. Cost is O(n) per message.
    """

    k: int

    def admits(self, receiver: int, sender: int, receiver_pos: Point, sender_pos: Point,
               known: Mapping[int, Point]) -> bool:
        d_s = distance(receiver_pos, sender_pos)
        closer = 0
        for j, p in known.items():
            if j == receiver or j == sender:
                continue
            d = distance(receiver_pos, p)
            if d < d_s or (d == d_s and j < sender):
                closer += 1
                if closer >= self.k:
                    return False
        return True


@dataclass(frozen=True, slots=True)
class Graph:
    """A fixed undirected graph given as an edge list."""

    edges: Iterable[tuple[int, int]] = ()

    def __post_init__(self) -> None:
        """Store each edge once, as (low id, high id), so lookups ignore direction."""
        object.__setattr__(self, "edges", frozenset((min(a, b), max(a, b)) for a, b in self.edges))

    def admits(self, receiver: int, sender: int, receiver_pos: Point, sender_pos: Point,
               known: Mapping[int, Point]) -> bool:
        return (min(receiver, sender), max(receiver, sender)) in self.edges


def admits_all(topology: Topology) -> bool:
    """Whether ``topology`` admits every sender whatever the positions (no range, no ranking)."""
    return isinstance(topology, Full) or (isinstance(topology, Disk) and topology.range is None)


def admit_matrix(topology: Topology, receivers: np.ndarray, senders: np.ndarray,
                 receiver_pos: np.ndarray, sender_pos: np.ndarray) -> np.ndarray | None:
    """``A[r, s]``: does receiver ``receivers[r]`` at ``receiver_pos[r]`` admit sender
    ``senders[s]`` whose message carries ``sender_pos[s]``, for every pair at once (the
    receiver's own pose included; the caller leaves it out). ``None`` for a topology decided per
    message (k-nearest ranks what each receiver has taken in).

    The disk compares squared distances (ten times cheaper than ``np.hypot`` over a swarm), which
    differ from :func:`math.hypot`'s in the last bits, so the pairs within 1e-9 relative of the
    range are decided again by :func:`distance`: the matrix is then the per-message answer
    exactly.
    """
    shape = (len(receivers), len(senders))
    if admits_all(topology):
        return np.ones(shape, dtype=bool)
    if isinstance(topology, Disk):
        r2 = topology.range ** 2
        d2 = np.subtract.outer(receiver_pos[:, 0], sender_pos[:, 0]) ** 2
        d2 += np.subtract.outer(receiver_pos[:, 1], sender_pos[:, 1]) ** 2
        out = d2 <= r2
        # squared distances are a few ulps from hypot's: decide the pairs near the edge again
        edge = (d2 > r2 * (1 - 1e-9)) & (d2 < r2 * (1 + 1e-9))
        for a, b in np.argwhere(edge):
            out[a, b] = distance(receiver_pos[a], sender_pos[b]) <= topology.range
        return out
    if isinstance(topology, Graph):
        size = int(max(receivers.max(initial=0), senders.max(initial=0))) + 1
        adj = np.zeros((size, size), dtype=bool)
        for a, b in topology.edges:
            if a < size and b < size:
                adj[a, b] = adj[b, a] = True
        return adj[np.ix_(receivers, senders)]
    return None


def topology_from_config(net: NetworkConfig) -> Topology:
    """The topology named by ``network.topology``."""
    if net.topology == "disk":
        return Disk(net.range)
    if net.topology == "full":
        return Full()
    if net.topology == "knn":
        return KNearest(net.k)
    if net.topology == "graph":
        return Graph(net.edges)
    raise ValueError(f"network.topology: unknown topology {net.topology!r}")
