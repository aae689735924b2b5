"""What several test modules share."""

import sys
import time

import numpy as np

# The Voronoi optimum for uniform phi and 9 robots, H_V = 1/108.
GRID3 = np.array([(x, y) for x in (1 / 6, 0.5, 5 / 6) for y in (1 / 6, 0.5, 5 / 6)])


def swarm_cli(*args: str) -> list[str]:
    """The argv of a ``swarm`` command in this interpreter (PATH need not hold the script)."""
    return [sys.executable, "-m", "swarm_emulator.experiments.cli", *args]


def binomial_interval(n: int, p: float, confidence: float) -> tuple[int, int]:
    """The central interval [lo, hi] of Binomial(n, p) holding at least ``confidence`` of its
    mass (at most (1 - confidence) / 2 outside on either side), computed exactly, so it is
    right for any n, not only where the normal approximation is."""
    import math

    tail = (1.0 - confidence) / 2
    if n == 0:
        return 0, 0
    logs = [math.lgamma(n + 1) - math.lgamma(k + 1) - math.lgamma(n - k + 1)
            + k * math.log(p) + (n - k) * math.log1p(-p) for k in range(n + 1)]
    pmf = np.exp(np.array(logs))
    below = np.concatenate([[0.0], np.cumsum(pmf)[:-1]])  # P(X < k)
    above = np.concatenate([np.cumsum(pmf[::-1])[::-1][1:], [0.0]])  # P(X > k)
    lo = int(np.flatnonzero(below <= tail).max())
    hi = int(np.flatnonzero(above <= tail).min())
    return lo, hi


def wait_for(predicate, timeout, what):
    """Poll ``predicate`` every 20 ms until it holds; fail naming ``what`` after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.02)
