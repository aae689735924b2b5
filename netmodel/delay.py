"""One-way delay models: ``sample(rng) -> seconds``, never negative.

A delay is latency plus jitter, and a jitter distribution is a modelling choice that changes the
result (a normal jitter rarely reorders messages sent 100 ms apart, an exponential tail does),
so each distribution is one small class and the config names it. Negative delays are impossible
by construction, never by clipping: clipping would pile probability mass at zero and shift the
mean; the normal model instead resamples, so its law is a normal truncated at zero, and each
class states its exact mean (``mean``) so measured delays can be checked against it.

All values are seconds; the config speaks milliseconds and :func:`delay_from_config` converts.
The models are stateless and take the generator as an argument, so one instance serves every
link of a receiver while each link draws from its own delay stream. A :class:`Constant` delay
draws nothing, and the receiver then does not even make that stream.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from swarm_emulator.netmodel.settings import NetworkConfig


def _check(latency: float, jitter: float = 0.0) -> None:
    if not (0 <= latency < math.inf and 0 <= jitter < math.inf):
        raise ValueError(f"delay: latency and jitter must be finite and >= 0, got {latency}, {jitter}")


class DelayModel(Protocol):
    @property
    def mean(self) -> float: ...

    def sample(self, rng: np.random.Generator) -> float: ...


@dataclass(frozen=True, slots=True)
class _Jittered:
    """The fields and checks every jittered delay shares: ``latency`` plus a jitter of scale
    ``jitter`` (seconds); each subclass is one distribution of that jitter."""

    latency: float
    jitter: float

    def __post_init__(self) -> None:
        _check(self.latency, self.jitter)


@dataclass(frozen=True, slots=True)
class Constant:
    """Always ``latency``; mean = latency. Draws nothing."""

    latency: float

    def __post_init__(self) -> None:
        _check(self.latency)

    @property
    def mean(self) -> float:
        return self.latency

    def sample(self, rng: np.random.Generator) -> float:
        return self.latency


class Normal(_Jittered):
    """N(latency, jitter^2) truncated to [0, inf) by resampling.

    mean = latency + jitter * phi(a) / (1 - Phi(a)) with a = -latency / jitter, which is latency
    itself to within 1e-6 relative once latency > 5 jitter. At most half of the draws are
    rejected (latency >= 0), so the loop is short.
    """

    __slots__ = ()

    @property
    def mean(self) -> float:
        if self.jitter == 0:
            return self.latency
        a = -self.latency / self.jitter
        pdf = math.exp(-0.5 * a * a) / math.sqrt(2 * math.pi)
        tail = 0.5 * math.erfc(a / math.sqrt(2))  # 1 - Phi(a)
        return self.latency + self.jitter * pdf / tail

    def sample(self, rng: np.random.Generator) -> float:
        while True:
            d = self.latency + self.jitter * rng.standard_normal()
            if d >= 0:
                return float(d)


class Uniform(_Jittered):
    """U(max(0, latency - jitter), latency + jitter); mean = (low + high) / 2.

    That is latency itself unless latency < jitter, where the lower bound is raised to 0 and the
    mean becomes (latency + jitter) / 2.
    """

    __slots__ = ()

    @property
    def low(self) -> float:
        return max(0.0, self.latency - self.jitter)

    @property
    def high(self) -> float:
        return self.latency + self.jitter

    @property
    def mean(self) -> float:
        return 0.5 * (self.low + self.high)

    def sample(self, rng: np.random.Generator) -> float:
        return float(rng.uniform(self.low, self.high))


class Exponential(_Jittered):
    """latency + Exp(mean = jitter): a hard floor with a long tail; mean = latency + jitter."""

    __slots__ = ()

    @property
    def mean(self) -> float:
        return self.latency + self.jitter

    def sample(self, rng: np.random.Generator) -> float:
        return self.latency + float(rng.exponential(self.jitter))


def delay_from_config(net: NetworkConfig) -> DelayModel:
    """The delay model of ``network.latency_ms``, ``jitter_ms`` and ``jitter`` (in seconds)."""
    latency, jitter = net.latency_ms / 1000.0, net.jitter_ms / 1000.0
    if jitter == 0:
        return Constant(latency)
    if net.jitter == "normal":
        return Normal(latency, jitter)
    if net.jitter == "uniform":
        return Uniform(latency, jitter)
    if net.jitter == "exponential":
        return Exponential(latency, jitter)
    raise ValueError(f"network.jitter: unknown jitter distribution {net.jitter!r}")
