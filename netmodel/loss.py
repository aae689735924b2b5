"""Packet loss models, one instance per link (receiver, sender).

Each model is one small class with ``drops(rng, distance) -> bool``. Models may keep state
(Gilbert-Elliott remembers whether the channel is in a burst), so the receiver creates a fresh
instance per link through the zero-argument factory returned by :func:`loss_from_config`; a
burst on one link then says nothing about another link, as with independent radio channels.

The random generator is passed in rather than owned, so that the receiver controls seeding (a
loss stream per link, apart from its delay stream, see :mod:`netmodel.link`). Every model draws
exactly one uniform number per message it decides, whatever its parameters, so with Bernoulli
loss the k-th message of a link is lost at p iff its uniform is below p: the messages lost at p
are among those lost at any larger p. A model whose ``lossless`` is true can never drop, and the
receiver then does not call it at all (no draw, no generator).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from swarm_emulator.netmodel.settings import NetworkConfig


class LossModel(Protocol):
    @property
    def lossless(self) -> bool: ...

    def drops(self, rng: np.random.Generator, distance: float) -> bool: ...


@dataclass(frozen=True, slots=True)
class Bernoulli:
    """Each message is lost independently with probability ``p``."""

    p: float

    @property
    def lossless(self) -> bool:
        return self.p == 0

    def drops(self, rng: np.random.Generator, distance: float) -> bool:
        return bool(rng.random() < self.p)


@dataclass(slots=True)
class GilbertElliott:
    """Bursty loss: a two-state Markov chain, the bad state drops everything, the good nothing.

    Parameterised by what an experiment wants to set, the mean loss ``p`` and the mean burst
    length ``b`` (messages): P(bad -> good) = r = 1/b, so bursts are geometric with mean b, and
    P(good -> bad) = q = p r / (1 - p), so the stationary probability of the bad state,
    q / (q + r), equals p. The chain starts in its stationary distribution (drawn from the
    first message's uniform), so the loss rate is p from the first message, not only in the
    limit.

    q <= 1 requires b >= p / (1 - p): good runs cannot be shorter than one message. Outside that
    the requested pair is impossible and the constructor raises rather than silently measuring
    a different loss rate.
    """

    p: float
    b: float
    bad: bool | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        if not 0 <= self.p < 1:
            raise ValueError(f"gilbert_elliott: loss must be in [0, 1), got {self.p}")
        if self.b < 1:
            raise ValueError(f"gilbert_elliott: burst_length must be >= 1, got {self.b}")
        if self.p_good_to_bad > 1:
            raise ValueError(
                f"gilbert_elliott: loss {self.p} needs burst_length >= {self.p / (1 - self.p):.3g}"
                f" (got {self.b}): good runs cannot be shorter than one message")

    @property
    def lossless(self) -> bool:
        return self.p == 0  # then q = 0 and the chain starts good: it never leaves it

    @property
    def p_bad_to_good(self) -> float:
        return 1.0 / self.b

    @property
    def p_good_to_bad(self) -> float:
        return self.p * self.p_bad_to_good / (1.0 - self.p)

    def drops(self, rng: np.random.Generator, distance: float) -> bool:
        """Step the chain with one uniform, then drop iff it is in the bad state.

        The first message draws its state from the stationary law instead of stepping.
        """
        u = rng.random()
        if self.bad is None:
            self.bad = bool(u < self.p)
        elif self.bad:
            self.bad = bool(u >= self.p_bad_to_good)
        else:
            self.bad = bool(u < self.p_good_to_bad)
        return self.bad


@dataclass(frozen=True, slots=True)
class Distance:
    """Loss grows with distance: p(d) = 1 - (1 - p) exp(-d / scale); p at d = 0."""

    p: float
    scale: float

    @property
    def lossless(self) -> bool:
        return False  # p(d) > 0 at any d > 0

    def probability(self, distance: float) -> float:
        return 1.0 - (1.0 - self.p) * math.exp(-distance / self.scale)

    def drops(self, rng: np.random.Generator, distance: float) -> bool:
        return bool(rng.random() < self.probability(distance))


def loss_from_config(net: NetworkConfig) -> Callable[[], LossModel]:
    """A factory of fresh per-link loss models for ``network.loss_model``.

    One instance is built here, so an impossible parameter set fails when the run starts.
    """
    if net.loss_model == "bernoulli":
        make: Callable[[], LossModel] = lambda: Bernoulli(net.loss)  # noqa: E731
    elif net.loss_model == "gilbert_elliott":
        make = lambda: GilbertElliott(net.loss, net.burst_length)  # noqa: E731
    elif net.loss_model == "distance":
        make = lambda: Distance(net.loss, net.loss_scale)  # noqa: E731
    else:
        raise ValueError(f"network.loss_model: unknown loss model {net.loss_model!r}")
    make()
    return make
