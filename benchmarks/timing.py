"""The one timing helper every benchmark here uses.

* :func:`repeat`: ``f(r)`` called ``reps`` times after a warm-up; wall (``perf_counter``) and
  CPU (``process_time``) times as :class:`Stats` (min, median, p90, max), in seconds;
* :func:`cpu_s` and :func:`rss_mb`: a process's CPU seconds and resident memory by pid, from
  ``/proc``;
* :func:`machine`: cores and CPU model from ``/proc/cpuinfo``; :func:`load`: the load average;
* :func:`reference_us`: the stated reference, one robot's Voronoi step (10 neighbours, uniform
  density, 100^2: ``experiments.run.capacity.reference_step_us``), timed on this machine;
* :func:`report`: a context manager that prints the machine, the reference if asked and the
  load average before, and the load average after, around a measurement.

Machines of this kind differ 2-3x in speed from one session to the next, so a speed figure is
read as a ratio to something measured in the same run, or beside the reference timed with it.
"""

from __future__ import annotations

import contextlib
import os
import statistics
import time
from dataclasses import dataclass
from pathlib import Path

CLK_TCK = os.sysconf("SC_CLK_TCK")


@dataclass(frozen=True)
class Stats:
    min: float
    median: float
    p90: float
    max: float

    @classmethod
    def of(cls, samples) -> "Stats":
        s = sorted(samples)
        return cls(s[0], statistics.median(s), s[int(0.9 * (len(s) - 1))], s[-1])

    def scaled(self, k: float) -> "Stats":
        return Stats(self.min * k, self.median * k, self.p90 * k, self.max * k)


def repeat(f, reps: int, warmup: int = 3) -> tuple[Stats, Stats]:
    """Wall and CPU time (seconds) of ``f(r)`` for r = 0 .. reps - 1, after ``warmup`` calls."""
    for r in range(warmup):
        f(r)
    wall, cpu = [], []
    for r in range(reps):
        t0, c0 = time.perf_counter(), time.process_time()
        f(r)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return Stats.of(wall), Stats.of(cpu)


def cpu_s(pid: int, main_thread: bool = False) -> float | None:
    """User + system CPU seconds of ``pid`` so far (``/proc/PID/stat``; of its main thread alone
    with ``main_thread``: the rest are zenoh's and numpy's), None once it is gone."""
    try:
        stat = f"/proc/{pid}/task/{pid}/stat" if main_thread else f"/proc/{pid}/stat"
        fields = Path(stat).read_text().rpartition(")")[2].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def host_jiffies() -> tuple[int, int]:
    """(busy, total) clock ticks of every core so far (``/proc/stat``'s cpu line; idle and
    iowait are not busy)."""
    ticks = [int(v) for v in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    return sum(ticks) - ticks[3] - ticks[4], sum(ticks)


def rss_mb(pid: int) -> float | None:
    """Resident memory of ``pid`` in MiB (``VmRSS``), None once it is gone (or a zombie)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return None


def machine() -> str:
    """'N cores, MODEL' from /proc/cpuinfo (what the tables of docs/benchmarks.md name)."""
    try:
        info = Path("/proc/cpuinfo").read_text()
    except OSError:
        return f"{os.cpu_count()} cores"
    models = [line.split(":", 1)[1].strip() for line in info.splitlines() if line.startswith("model name")]
    return f"{len(models) or os.cpu_count()} cores, {models[0] if models else 'unknown CPU'}"


def load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def reference_us() -> float:
    """The stated reference: one robot's Voronoi step (10 neighbours, uniform, 100^2), median
    of 400 calls over 8 layouts, in microseconds."""
    from swarm_emulator.experiments.run import capacity

    return capacity.reference_step_us(budget_s=1.0)


@contextlib.contextmanager
def report(reference: bool = False):
    """Print the machine and the load average (and the reference step) before the body, the
    load average after it. Yields a dict with ``machine``, ``load_before``, ``reference_us``
    (None unless asked) and, after the body, ``load_after``."""
    got = {"machine": machine(), "load_before": load(), "reference_us": None}
    if reference:
        got["reference_us"] = reference_us()
    print(f"machine: {got['machine']}; load average before: {got['load_before']}"
          + (f"; reference step {got['reference_us']:.0f} us" if reference else ""), flush=True)
    try:
        yield got
    finally:
        got["load_after"] = load()
        print(f"load average after: {got['load_after']}", flush=True)
