"""Where a step of ``swarm sim`` goes at large swarms: network model against geometry.

    python benchmarks/bench_sim_network.py 100 3 --set network.range=0.3
    python benchmarks/bench_sim_network.py 1000 0.1 --set 'network.topology="full"' \
        --set environment.resolution=50

Runs the Voronoi law (``control.law = "voronoi"``, a tolerance no run reaches) for the given
number of robots and simulated seconds, and prints the CPU time (``time.process_time``, so that
other work on a shared machine inflates it less than wall time) spent per simulated tick in:

* network: ``_deliver`` (the topology for all pairs, counting, batches or per-pose offers) and
  ``_take_polled`` (releases into the neighbour tables);
* ``RobotLogic.tick``: the neighbour table's staleness pass plus the control step, and of that
  ``control.robot_control``, the geometry (Voronoi cell and its integrals);
* the supervisor's sample (H_alpha over the swarm, records, merged counters), once per
  ``1 / run.metrics_hz``.

Ticks include the warm-up before t = 0, in which robots only publish (no control step), so the
control figure per running step is the printed one times ticks / steps. The last line is the
figure issue 8 sets targets for, the CPU time of a simulated step after t = 0: a tick with
control steps plus a sample (one per tick at the default rates), each averaged over its kind.
"""

from __future__ import annotations

import argparse
import collections
import tempfile
import time
from pathlib import Path

from swarm_emulator.agent import control, logic
from swarm_emulator.experiments import config as C
from swarm_emulator.experiments import sim


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("n_robots", type=int)
    ap.add_argument("duration_s", type=float)
    ap.add_argument("--set", action="append", default=[], help="a scenario override, key=value")
    args = ap.parse_args()
    cfg = C.load(None, [f"swarm.n_robots={args.n_robots}", 'control.law="voronoi"',
                        f"run.duration_s={args.duration_s}", "run.tolerance=1e-12", *args.set])
    spent: dict[str, float] = collections.defaultdict(float)
    calls: collections.Counter = collections.Counter()

    def timed(owner, name: str, key: str) -> None:
        f = getattr(owner, name)

        def wrapper(*a, **k):
            calls[key] += 1
            t0 = time.process_time()
            try:
                return f(*a, **k)
            finally:
                spent[key] += time.process_time() - t0
                if name == "_tick" and a[2]:  # a[2]: started (t >= 0), with control steps
                    spent["running tick"] += time.process_time() - t0
        setattr(owner, name, wrapper)

    parts = [(sim._Simulation, "_tick", "tick, all robots"),
             (sim._Simulation, "_deliver", "- network: deliver"),
             (sim._Simulation, "_take_polled", "- network: take"),
             (logic.RobotLogic, "tick", "- RobotLogic.tick"),
             (control, "robot_control", "  - of which robot_control (geometry)"),
             (sim._Simulation, "_sample", "supervisor sample")]
    for owner, name, key in parts:
        timed(owner, name, key)
    t0 = time.process_time()
    with tempfile.TemporaryDirectory() as out:
        s = sim.simulate(cfg, Path(out))
    total = time.process_time() - t0
    ticks = calls["tick, all robots"]
    print(f"{args.n_robots} robots, {' '.join(args.set)}: {ticks} ticks ({s['steps']} with control "
          f"steps), {calls['supervisor sample']} samples, CPU {total:.2f} s; delivered "
          f"{s['delivered']}, dropped_range {s['dropped_range']}")
    for _, _, key in parts:
        n = ticks if key != "supervisor sample" else calls[key]
        print(f"  {key:40s} {spent[key]:8.3f} s  {1e3 * spent[key] / max(n, 1):8.2f} ms each "
              f"{'tick' if key != 'supervisor sample' else 'sample'}")
    step = (spent["running tick"] / max(s["steps"], 1)
            + spent["supervisor sample"] / max(calls["supervisor sample"], 1))
    print(f"  {'per simulated step (running tick + sample)':50s} {1e3 * step:8.2f} ms")


if __name__ == "__main__":
    main()
