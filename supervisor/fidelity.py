"""Whether an emulated run delivered what its scenario configured: the ``fidelity`` verdict.

An emulator whose own machine is overloaded adds delay no one configured, ticks late or not at
all, and ends late: a study of the network's effect on a controller then measures the machine.
The supervisor compares what the run delivered with what was asked and says ``ok`` or
``degraded`` (with every reason and the figures) in ``summary.json``, the last line and sweep
rows; while the run goes, a window past the same delay and tick thresholds is an
``overloaded`` event.

The figures:

* intrinsic delay: the measured delay of the poses taken in minus the configured delay model's
  mean (``netmodel.delay``), mean and p99. An idle machine's 10-robot run measures 3-6 ms: the
  polling granularity of ``network.poll_ms`` and the phase slots. A relayed pose counts from
  its availability at the relay, plus, when its message reached the robot after the tick it
  was put for, the time from that tick until the robot took it in: a pose reaches the control
  loop only at a tick, so that is how much later than its network delivered it the robot
  used it (``netmodel.link.Receiver.take_decided``). Robots measure delays from
  their start on: before it they stand still while the last of them start, and what the
  network did then cannot touch the run (docs/benchmarks.md, "Scale", says how much of a
  200-robot run came in that time);
* late ticks: control ticks that started after their deadline, as a fraction of all ticks;
* missed ticks: ticks skipped by a schedule that fell behind (a late robot skips to its grid);
* heartbeat slip: the longest gap between the supervisor's heartbeats beyond their period
  (robots' watchdogs count on them);
* end overshoot: how far past ``run.duration_s`` the run ended (only a run that ran to its end);
* undelivered (relayed runs): the poses a relay's model delivered that their robot never took
  in (a message lost between relay and robot), as a fraction of those delivered.

The thresholds are :data:`LIMITS`; a simulated run is exact by construction.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from swarm_emulator.netmodel.delay import delay_from_config
from swarm_emulator.netmodel.link import delay_mean_std, delay_percentile

# past any of these, the run is degraded
LIMITS = {
    "intrinsic_delay_mean_ms": 20.0,  # 4x an idle machine's 10-robot run
    "intrinsic_delay_p99_periods": 1.0,  # a pose older than one control period at p99
    "late_ticks": 0.01,  # fraction of ticks
    "missed_ticks": 0.01,  # fraction of ticks
    "heartbeat_slip_s": 1.0,  # the default watchdog (5 s) waits five of these
    "end_overshoot_s": 2.0,
    "undelivered": 0.01,  # fraction of the poses a relay delivered
}


def figures(totals: Mapping[str, float], net, rate_hz: float) -> dict[str, float | None]:
    """The delivered figures of the robots' merged counters (None where nothing was measured)."""
    configured = delay_from_config(net).mean
    mean, _ = delay_mean_std(totals)
    p99 = delay_percentile(totals, 0.99)
    ticks = totals.get("ticks", 0)
    due = ticks + totals.get("missed_ticks", 0)
    fig = {
        "intrinsic_delay_mean_ms": None if math.isnan(mean) else round(1e3 * (mean - configured), 3),
        "intrinsic_delay_p99_ms": None if math.isnan(p99) else round(1e3 * (p99 - configured), 3),
        "late_ticks": round(totals.get("late_ticks", 0) / ticks, 5) if ticks else None,
        "missed_ticks": round(totals.get("missed_ticks", 0) / due, 5) if due else None,
        "period_ms": 1e3 / rate_hz,
    }
    if "undelivered" in totals:  # robots whose relay decides (netmodel.link.Receiver.take_decided)
        handed = totals.get("delivered", 0) + totals["undelivered"]
        fig["undelivered"] = round(totals["undelivered"] / handed, 5) if handed else None
    return fig


def reasons(fig: Mapping[str, float | None]) -> list[str]:
    """What in ``fig`` is past its limit, each as a short phrase with the figure and the limit."""
    out = []
    mean, p99 = fig.get("intrinsic_delay_mean_ms"), fig.get("intrinsic_delay_p99_ms")
    if mean is not None and mean > LIMITS["intrinsic_delay_mean_ms"]:
        out.append(f"intrinsic delay {mean:.1f} ms mean > {LIMITS['intrinsic_delay_mean_ms']:g} ms")
    limit_p99 = LIMITS["intrinsic_delay_p99_periods"] * fig["period_ms"]
    if p99 is not None and p99 > limit_p99:
        out.append(f"intrinsic delay {p99:.0f} ms p99 > one control period ({limit_p99:g} ms)")
    for key, what in (("late_ticks", "late ticks"), ("missed_ticks", "missed ticks"),
                      ("undelivered", "relayed poses not taken in")):
        v = fig.get(key)
        if v is not None and v > LIMITS[key]:
            out.append(f"{what} {100 * v:.1f} % > {100 * LIMITS[key]:g} %")
    slip = fig.get("heartbeat_slip_s")
    if slip is not None and slip > LIMITS["heartbeat_slip_s"]:
        out.append(f"heartbeat slipped {slip:.1f} s > {LIMITS['heartbeat_slip_s']:g} s")
    over = fig.get("end_overshoot_s")
    if over is not None and over > LIMITS["end_overshoot_s"]:
        out.append(f"ended {over:.1f} s past run.duration_s > {LIMITS['end_overshoot_s']:g} s")
    return out


def verdict(fig: Mapping[str, float | None]) -> dict:
    """summary.json's ``fidelity``: ``ok`` or ``degraded``, why, and the figures."""
    why = reasons(fig)
    return {"verdict": "degraded" if why else "ok", "reasons": why, "figures": dict(fig)}


def simulated() -> dict:
    """A simulated run's verdict: its clock waits for every robot, so nothing comes late."""
    return {"verdict": "ok", "reasons": [], "figures": {"simulated": True}}


def describe(fidelity: Mapping | None) -> str:
    """The verdict as the last line of a run says it."""
    if not fidelity:
        return "fidelity unknown"
    if fidelity["verdict"] == "ok":
        return "fidelity: ok"
    return f"fidelity: degraded ({'; '.join(fidelity['reasons'])})"


class Window:
    """The figures over the last ``seconds`` of merged counters, for ``overloaded`` events."""

    def __init__(self, seconds: float = 2.0):
        self.seconds = seconds
        self._history: list[tuple[float, dict]] = []
        self.overloaded = False

    def update(self, t: float, totals: Mapping[str, float], net, rate_hz: float) -> tuple[str, list[str]] | None:
        """Take the merged counters at ``t``; returns ("overloaded", reasons) when a window first
        goes past a limit and ("recovered", []) when one is back within all of them."""
        self._history.append((t, dict(totals)))
        while len(self._history) > 1 and self._history[1][0] <= t - self.seconds:
            self._history.pop(0)
        t_old, old = self._history[0]
        if t - t_old < self.seconds / 2:
            return None
        delta = {k: v - old.get(k, 0) for k, v in totals.items()
                 if isinstance(v, (int, float)) and k not in ("delay_min", "delay_max")}
        why = reasons(figures(delta, net, rate_hz))
        if why and not self.overloaded:
            self.overloaded = True
            return "overloaded", why
        if not why and self.overloaded:
            self.overloaded = False
            return "recovered", []
        return None
