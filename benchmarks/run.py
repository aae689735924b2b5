"""Run rows of docs/benchmarks.md and print them as the page shows them.

    python benchmarks/run.py ROW [ROW ...] [--save FILE.json]
    python benchmarks/run.py --list

ROWS below is the table: each row's name, the area (the page's section) it belongs to, what it
measures, and the function of a script in this directory that measures it. Each row runs in
turn; the script's own output and the load average before and after each row go to stderr,
and at the end stdout gets the Markdown rows (name, what is measured, figure, ratio, machine,
command), then the machine, the stated reference step (``timing.reference_us``) and each
row's load average. ``--save`` also writes all of it, with every row's numbers, as JSON, which
``benchmarks/compare.py`` compares between two runs (before and after a change, say).

Each script runs alone too, with more options and a fuller table: ``python benchmarks/NAME.py
--help``.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import json
import platform
import sys
import time
from pathlib import Path

import timing

FULL = ['network.topology="full"']
# name, area, what is measured, script, function, keyword arguments
ROWS = [
    ("control-step", "Control and geometry",
     "One robot's control step (`control.robot_control`), 10 neighbours, 100^2 grid, the paper's "
     "Gaussians: median of 400 calls, for Voronoi, alpha = -1, alpha = -8 and the potential field",
     "control", "row_step", {}),
    ("allocator", "Control and geometry",
     "The alpha = -1 step above with glibc's default allocator (a process that never calls "
     "`control.tune_allocator`) against the tuned one",
     "control", "row_allocator", {}),
    ("geometry-100", "Control and geometry",
     "H_V (`control.cost`: exact Voronoi cells all at once, then their integrals) of 100 random "
     "robots, the paper's Gaussians, CPU median of 30 from a cold cache, against the cell-by-cell loop",
     "geometry", "row", {"n": 100}),
    ("geometry-1000", "Control and geometry", "The same for 1000 robots",
     "geometry", "row", {"n": 1000}),
    ("sim-100-full", "Simulator",
     "A `swarm sim` step (Voronoi: a tick and a sample, CPU), 100 robots, full topology, 3 s, "
     "against `all_controls` + `cost` of the same positions in the same run; median of 3 runs",
     "sim", "row", {"n_robots": 100, "duration_s": 3, "sets": FULL}),
    ("sim-100-range", "Simulator", "The same at `network.range = 0.3`",
     "sim", "row", {"n_robots": 100, "duration_s": 3, "sets": ["network.range=0.3"]}),
    ("sim-1000-full", "Simulator", "The same with 1000 robots, full topology, 50^2 grid, 2 s",
     "sim", "row", {"n_robots": 1000, "duration_s": 2, "sets": FULL + ["environment.resolution=50"]}),
    ("bodies-100", "Simulator",
     "A `swarm sim` step as `sim-100-full` of unicycles (`swarm.dynamics = \"unicycle\"`) with "
     "bodies of radius 0.02 behind the barrier (`safety.filter = \"barrier\"`, collisions counted), "
     "against points with no filter, in turn in the same process; median of 3 each",
     "sim", "row_bodies", {"n_robots": 100, "duration_s": 3, "sets": FULL, "radius": 0.02}),
    ("bodies-1000", "Simulator", "The same with 1000 robots of radius 0.005, as `sim-1000-full`",
     "sim", "row_bodies", {"n_robots": 1000, "duration_s": 2, "sets": FULL + ["environment.resolution=50"],
                           "radius": 0.005}),
    ("sim-fig5", "Simulator",
     "`swarm sim` of figure 5 (10 robots, alpha = -1, 40 simulated s, to convergence): CPU time "
     "of a warm run (a process's first also pays its imports: `python benchmarks/sim.py --fig5`)",
     "sim", "row_fig5", {}),
    ("emulator-ideal", "Emulator",
     "`swarm run` of figure 5 (10 robots, 12 processes) on an ideal link: the delay the loop "
     "adds (zenoh and the 5 ms poll), against `swarm sim` of the same config",
     "emulator", "row", {"which": "ideal"}),
    ("emulator-loss", "Emulator",
     "Loss 0.3 (Bernoulli), latency 50 ms, normal jitter 10 ms, 10 robots, 20 s: measured against configured",
     "emulator", "row", {"which": "loss"}),
    ("emulator-bursts", "Emulator", "The same with Gilbert-Elliott loss 0.3 in bursts of 5",
     "emulator", "row", {"which": "bursts"}),
    ("emulator-crash", "Emulator",
     "3 of 10 robots crashed at t = 5 s (Voronoi, 30 s): the supervisor's detection latency",
     "emulator", "row", {"which": "crash"}),
    ("scale-10", "Scale",
     "10 robots, no transport flag (direct), full topology, Voronoi, 20 s: a robot's CPU against "
     "a bare zenoh client's with the same fan-out, the delay against theirs (the floor)",
     "scale", "row", {"n": 10}),
    ("scale-30", "Scale", "The same with 30 robots (relayed)", "scale", "row", {"n": 30}),
    ("scale-100", "Scale", "The same with 100 robots (relayed)", "scale", "row", {"n": 100}),
    ("scale-100-range", "Scale",
     "100 robots (relayed) at range 0.3, 20 s, against 10 robots at range 0.3",
     "scale", "row", {"n": 100, "rng": 0.3, "base": 10}),
    ("scale-200", "Scale", "200 robots (relayed) at range 0.2, 20 s: more than two cores",
     "scale", "row", {"n": 200, "rng": 0.2}),
    ("per-host", "Scale",
     "Robot processes on one 2-core host, 10, 100 and 200 robots at range 0.2 with no flag, 20 s "
     "each, beside 100 bare zenoh clients that wake once a tick (one message in, one out) in the same run",
     "scale", "row_per_host", {}),
    ("scale-direct", "Scale",
     "Every pose its own zenoh message (`network.transport = \"direct\"`), full topology, 10, 30 and 50 "
     "robots, 20 s each, with their floors",
     "scale", "row_direct", {}),
    ("direct-vs-relay", "Scale", "10 robots, full topology, 20 s, each transport forced",
     "scale", "row_transports", {}),
    ("startup", "Start-up",
     "`swarm run` from launch to t0 (Voronoi, range 0.3), robots forked from the fork server "
     "against spawned with `subprocess`, 10 and 100 robots, 3 rounds",
     "startup", "row", {}),
    ("startup-window", "Start-up",
     "`run.start_window` (forked robots connecting at once: 0 for no limit, 8, 16, 32) at 100 "
     "and 200 robots, 3 rounds",
     "startup", "row_window", {}),
    ("secure", "Security",
     "100-byte round trips between two clients through a plain and a `--secure` router (login "
     "and ACL), 3 rounds of 3000 each, alternating",
     "security", "row", {}),
    ("cluster-sweep", "Sweeps",
     "16 simulated runs of figure 5 on a two-worker Dask `LocalCluster` against `--jobs 2`, "
     "3 rounds, alternating",
     "cluster", "row", {}),
    ("jobs", "Sweeps",
     "Emulated runs at once: 4 runs of figure 5 (10 robots, 20 s) with `--jobs 1` and "
     "`--jobs 2`, and one run of 30 robots alone",
     "jobs", "row", {}),
    ("backends", "Sweeps",
     "`benchmarks/backends.toml` (5 cells of figure 5, 40 s, 3 seeds) on both backends: "
     "H_final, cell by cell",
     "backends", "row", {}),
    ("soak", "Endurance",
     "30 robots for 600 s, never converging: memory and CPU, first minute against last",
     "soak", "row", {}),
]
BY_NAME = {r[0]: r for r in ROWS}
HEAD = ("| row | what is measured | figure | ratio | machine | command |\n"
        "|---|---|---|---|---|---|")


def command(name: str) -> str:
    return f"`python benchmarks/run.py {name}`"


def measure(name: str) -> dict:
    _, _, _, script, function, kwargs = BY_NAME[name]
    before, t0 = timing.load(), time.monotonic()
    print(f"== {name}: load average before {before}", file=sys.stderr, flush=True)
    with contextlib.redirect_stdout(sys.stderr):
        got = getattr(importlib.import_module(script), function)(**kwargs)
    got.update(load_before=before, load_after=timing.load(), seconds=time.monotonic() - t0)
    print(f"== {name}: load average after {got['load_after']} ({got['seconds']:.0f} s)",
          file=sys.stderr, flush=True)
    return got


def markdown(name: str, got: dict, machine: str) -> str:
    what = BY_NAME[name][2]
    cells = [got["figure"].replace("|", "\\|"), got["ratio"].replace("|", "\\|"),
             f"{machine} (load {got['load_before'].split()[0]} -> {got['load_after'].split()[0]})"]
    return f"| `{name}` | {what} | {' | '.join(cells)} | {command(name)} |"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rows", nargs="*", metavar="ROW")
    ap.add_argument("--save", type=Path, help="also write the results as JSON here")
    ap.add_argument("--list", action="store_true", help="list the rows and exit")
    a = ap.parse_args()
    if a.list or not a.rows:
        for name, area, what, script, function, _ in ROWS:
            print(f"{name:16s} {area:22s} benchmarks/{script}.py::{function}")
        return 0
    unknown = [r for r in a.rows if r not in BY_NAME]
    if unknown:
        ap.error(f"no such row: {', '.join(unknown)} (--list lists them)")
    machine = timing.machine()
    reference = timing.reference_us()
    results = {name: measure(name) for name in a.rows}
    print(HEAD)
    for name, got in results.items():
        print(markdown(name, got, machine))
    print(f"\nmachine: {machine}; reference step {reference:.0f} us")
    for name, got in results.items():
        print(f"{name}: load average {got['load_before']} before, {got['load_after']} after, "
              f"{got['seconds']:.0f} s")
    if a.save:
        a.save.write_text(json.dumps({"machine": machine, "reference_us": reference,
                                      "python": platform.python_version(), "rows": results}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
