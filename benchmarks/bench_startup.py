"""How long ``swarm run`` takes from launch to t0 (summary.json's ``startup_s``), by swarm size
and way of starting the robots, as ratios to the 10-robot start-up of the same round.

    python benchmarks/bench_startup.py [--sizes 10,50,100] [--modes fork,spawn] [--rounds 3]
                                       [--set KEY=VALUE ...] [--before PYTHON] [--out DIR]

Each cell is a real ``swarm run`` of the Voronoi law on a uniform density at gain 4, range 0.3,
``swarm run``'s default transport (direct below 30 robots, relayed from 30), for 2 s of run time
(only the start-up is measured). A mode is ``fork`` (``run.robot_start = "fork"``, the default)
or ``spawn`` (``"spawn"``: every robot with ``subprocess``); a mode may carry a window, e.g.
``fork@0`` is ``run.start_window = 0`` (no limit), ``fork@16`` 16; or ``before``: ``swarm run``
of another installation, ``--before PYTHON`` (an interpreter with the code before the fork
server installed: ``git archive ee5dcdb | tar -x -C base && python -m venv v && v/bin/pip
install ./base``), without either setting. Every round runs every mode
and size once, in turn, so a mode's ratios come from one stretch of the machine's load; the
machine's speed varies 2-3x from one session to the next, the ratios less. Per round and mode
it prints the start-up of each size and its ratio to that round's 10-robot start-up (the
smallest size), then the median ratio over the rounds. A run that reached t0 but failed later
(200 robots do not run on two cores) still has its start-up measured, and is marked.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SCENARIO = ['control.law="voronoi"', "control.gain=4.0", 'environment.density="uniform"',
            "network.range=0.3", "run.tolerance=1e-12", "run.startup_timeout_s=120",
            "run.duration_s=2"]


def cell(out: Path, n: int, mode: str, extra: list[str], before: str | None) -> tuple[float | None, bool]:
    """startup_s of one run (None if it never reached t0), and whether the run completed."""
    start, _, window = mode.partition("@")
    sets = SCENARIO + [f"swarm.n_robots={n}", *extra]
    if mode != "before":
        sets.append(f'run.robot_start="{start}"')
    if window:
        sets.append(f"run.start_window={int(window)}")
    run_dir = out / f"{mode.replace('@', '-w')}-{n}-{time.strftime('%H%M%S')}"
    python = before if mode == "before" else sys.executable
    argv = [python, "-m", "swarm_emulator.experiments.cli", "run", "--out", str(run_dir)]
    for s in sets:
        argv += ["--set", s]
    with open(f"{run_dir}.log", "wb") as log:
        rc = subprocess.run(argv, stdout=log, stderr=subprocess.STDOUT).returncode
    try:
        summary = json.loads((run_dir / "summary.json").read_text())
    except OSError:
        return None, False  # it did not reach t0 (or wrote no summary)
    return summary.get("startup_s"), rc == 0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="10,50,100")
    parser.add_argument("--modes", default="fork,spawn", help="fork, spawn, fork@WINDOW (comma-separated)")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--set", action="append", default=[], help="more config overrides")
    parser.add_argument("--before", metavar="PYTHON", help="the interpreter of mode 'before'")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    if "before" in args.modes.split(",") and not args.before:
        parser.error("mode 'before' needs --before PYTHON")
    out = args.out or Path(tempfile.mkdtemp(prefix="bench-startup-"))
    out.mkdir(parents=True, exist_ok=True)
    sizes = [int(n) for n in args.sizes.split(",")]
    modes = args.modes.split(",")
    ratios: dict[tuple[str, int], list[float]] = {}
    for r in range(args.rounds):
        for mode in modes:
            load = os.getloadavg()[0]
            got = {n: cell(out, n, mode, args.set, args.before) for n in sizes}
            base = got[sizes[0]][0]
            parts = []
            for n in sizes:
                s, ok = got[n]
                ratio = s / base if s is not None and base else None
                if ratio is not None:
                    ratios.setdefault((mode, n), []).append(ratio)
                parts.append(f"{n}: {'no t0' if s is None else f'{s:.1f} s'}"
                             + ("" if ratio is None or n == sizes[0] else f" ({ratio:.2f}x)")
                             + ("" if ok or s is None else " (failed after t0)"))
            print(f"round {r} {mode:8s} (load {load:.1f}): " + ", ".join(parts), flush=True)
    print()
    for mode in modes:
        print(f"{mode:8s} median ratio to {sizes[0]} robots: " + ", ".join(
            f"{n}: {statistics.median(ratios[mode, n]):.2f}x ({len(ratios[mode, n])} rounds)"
            for n in sizes[1:] if ratios.get((mode, n))))
    print(f"\nrun directories: {out}")


if __name__ == "__main__":
    main()
