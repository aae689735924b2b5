"""Before a run: whether this machine can carry the swarm, from a quick measurement.

A robot process costs, per control tick, a fixed part (its loop, its own pose and telemetry,
waking up: more for a direct robot, which polls every ``network.poll_ms``), a part per pose it
takes in (a direct robot receives each pose as a message; a relayed one gets only the poses
its relay's model delivers to it, in one message a tick) and its law's step. The fixed and
per-pose parts are those measured on machines of this project's kind (docs/benchmarks.md,
"Scale"; ``python benchmarks/run.py ROW`` measures a row again):

* direct: 2.4 ms + 20 us per pose received (row ``scale-direct``, on the Intel Xeon: 10 robots
  on the full topology 2.9 % of a core at 10 Hz; 50: 3.5 %);
* relayed: 0.32 ms + 1 us per pose delivered (row ``per-host`` and ``python benchmarks/scale.py
  --sizes 10,125,150 --ranges 0.2 --extra "" --no-floor`` on the AMD EPYC at speed 1.85: 100
  robots at range 0.2 0.65 %, 125 0.7 % of a core, less their law's step; the rows of the
  Intel Xeon, 0.95 ms, were a robot that took two messages a tick in numpy);

scaled by this machine's speed against that one's on a stated reference (one robot's Voronoi
step, :data:`REFERENCE_STEP_US` there, timed here in ~40 ms; machines of this kind differ 2-3x
from one session to the next, which is why); the law's step is the scenario's
own law timed here on a view of as many neighbours as the topology gives. When the robots
together ask more than :data:`ROBOT_SHARE` of the cores (the router, relays and supervisor need
the rest), ``swarm run`` says so before starting and names the ways out. It is an estimate:
the run's own fidelity verdict (``supervisor.fidelity``) is what tells afterwards.
"""

from __future__ import annotations

import math
import os
import statistics
import time
from dataclasses import dataclass

import numpy as np

from swarm_emulator.agent import control, laws
from swarm_emulator.agent.density import Grid, Uniform, density_from_config

# the reference step where the costs below hold: 57-66 us on that machine, whose 10 direct and 30
# relayed robots cost 2.3 % and 1.1 % of a core (docs/benchmarks.md, rows scale-10 and scale-30),
# times 0.57: a cell's moments in plain floats (voronoi._small_moments) made the step itself that
# much faster on one machine (the median of 60 alternations in one process with the numpy
# moments of `git show 1a778ab:agent/voronoi.py`), and `speed` is the machine's, not the code's;
# times 0.68 again: the cell's neighbours sorted and its step finished in plain floats (the
# median of 60 such alternations with robot_control of `git show 2496b5f:agent/control.py`
# and its voronoi.py)
REFERENCE_STEP_US = 60.0 * 0.57 * 0.68
DIRECT_TICK_S, DIRECT_POSE_S = 2.4e-3, 20e-6
RELAYED_TICK_S, RELAYED_POSE_S = 0.32e-3, 1.0e-6
# of the cores: relayed robots at range 0.2 on the AMD EPYC at speed 1.85 are estimated at 0.83
# cores (125 robots, ran ok), 1.01 (150, at the edge: ok and degraded) and 1.38 (200, degraded);
# the supervisor, relay and router took ~0.4 of a core besides (docs/benchmarks.md, per-host)
ROBOT_SHARE = 0.6


@dataclass(frozen=True)
class Estimate:
    cores_needed: float  # by the robots, at control.rate_hz
    cores: int
    per_tick_ms: float  # one robot's tick
    speed: float  # this machine's time for the reference step over the reference machine's

    @property
    def fits(self) -> bool:
        return self.cores_needed <= ROBOT_SHARE * self.cores


def _median_us(call, budget_s: float = 0.04, most: int = 400) -> float:
    """The median time (us) of ``call(k)`` for k = 0, 1, ... within a time budget."""
    times, spent = [], 0.0
    # at least 8 calls, unless they are slow: a law that takes a second is timed once
    while len(times) < most and (spent < budget_s or (len(times) < 8 and spent < 5 * budget_s)):
        start = time.perf_counter()
        call(len(times))
        times.append(time.perf_counter() - start)
        spent += times[-1]
    return 1e6 * statistics.median(times)


def reference_step_us(budget_s: float = 0.04) -> float:
    """The reference: one robot's Voronoi step with 10 neighbours, uniform density, 100^2,
    cycling over 8 random layouts (``benchmarks/timing.py`` times it beside every speed figure)."""
    law, grid = control.Law("voronoi", alpha=-math.inf, gain=4.0), Grid(100, Uniform())
    layouts = [control.initial_positions(11, seed, "random") for seed in range(8)]
    return _median_us(lambda k: control.robot_control(layouts[k % 8][0], layouts[k % 8][1:], law, grid),
                      budget_s)


def neighbours(cfg) -> int:
    """How many poses a robot of the scenario takes in per tick (spread evenly over Q)."""
    n, net = cfg.swarm.n_robots, cfg.network
    if net.topology == "knn":
        return min(n - 1, net.k)
    if net.topology == "graph":
        return min(n - 1, math.ceil(2 * len(net.edges) / n))
    if net.topology == "full" or net.range is None:
        return n - 1
    return min(n - 1, math.ceil((n - 1) * min(1.0, math.pi * net.range ** 2)))


def estimate(cfg, relay: bool) -> Estimate:
    """What the scenario's robots ask of this machine (``relay``: the transport it will use)."""
    n, k = cfg.swarm.n_robots, neighbours(cfg)
    speed = reference_step_us() / REFERENCE_STEP_US
    law = laws.make_law(cfg)
    grid = Grid(cfg.environment.resolution, density_from_config(cfg.environment))
    P = control.initial_positions(k + 1, cfg.swarm.seed, "random")
    ids = np.arange(1, k + 1)
    view = laws.View(0, 1.0, 1.0 / cfg.control.rate_hz, P[0], ids, P[1:], np.zeros(k), grid)
    try:
        step_s = _median_us(lambda k: law.control(view), budget_s=0.02) / 1e6
    except Exception:  # a law that raises on a made-up view: its errors are the run's to count
        step_s = 0.0
    fixed = (RELAYED_TICK_S + RELAYED_POSE_S * k) if relay else (DIRECT_TICK_S + DIRECT_POSE_S * k)
    per_tick = fixed * speed + step_s
    return Estimate(n * cfg.control.rate_hz * per_tick, os.cpu_count() or 1, 1e3 * per_tick, speed)


def warning(cfg, relay: bool) -> str | None:
    """The line ``swarm run`` prints before a swarm this machine cannot carry, or None."""
    e = estimate(cfg, relay)
    if e.fits:
        return None
    return (f"{cfg.swarm.n_robots} robots at {cfg.control.rate_hz:g} Hz ask about "
            f"{e.cores_needed:.1f} of this machine's {e.cores} cores ({e.per_tick_ms:.2f} ms a "
            f"tick each; the robots can have about {ROBOT_SHARE * e.cores:.1f}): expect a "
            "degraded run. Ways out: spread the robots over hosts (swarm router, swarm agent; "
            "docs: Several hosts), fewer robots or a lower control.rate_hz, or swarm sim")
