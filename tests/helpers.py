"""What several test modules share."""

import csv
import subprocess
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
    """Poll ``predicate`` every 20 ms until it holds; fail naming ``what`` after ``timeout`` s.
    For what the ``swarm`` fixture's waits do not see: processes started by hand, a test's own
    zenoh client."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.02)


def spawn(*args, **kw):
    """A CLI process in its own session, as the runner starts them (so stop_all can end its group)."""
    return subprocess.Popen(swarm_cli(*args), start_new_session=True, **kw)


# A tolerance no run reaches: a few robots converge within seconds, and a test that breaks a
# run part-way must find it still going however slow the machine.
NEVER_CONVERGES = "run.tolerance=1e-12"


def run_started(run_dir, rows=2):
    """The supervisor of a run started by hand or through the CLI (a run of the ``swarm``
    fixture has ``wait_samples``) has started the robots and sampled more than ``rows`` times."""
    metrics = run_dir / "metrics.csv"
    return lambda: metrics.exists() and len(metrics.read_text().splitlines()) > rows + 1


def story(events):
    """A run's events without the fidelity reports (``overloaded``, ``recovered``), which a
    busy test machine may add to any run: what the tests that list a run's events expect."""
    return [e for e in events if e["event"] not in ("overloaded", "recovered")]


def csvrows(path):
    """The rows of a CSV file as dicts."""
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def refused_by_reason(summary: dict) -> dict[str, dict[str, int]]:
    """summary.json's ``refused``, the reasons that counted something only."""
    return {kind: {r: n for r, n in counts.items() if n} for kind, counts in summary["refused"].items()}
