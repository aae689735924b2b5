"""How closely the two backends agree: ``benchmarks/backends.toml`` on ``swarm sim`` and on the
multi-process emulator, row by row (same cell, same seed), with the agreement printed as a
markdown table for docs/studies.md.

    python benchmarks/bench_backends.py --out /tmp/backends    # ~12 min here: 15 emulated runs

Both sweeps are kept in --out (``sim/`` and ``emulator/``); ``--resume`` continues them.
"""

from __future__ import annotations

import argparse
import csv
import statistics
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def rows(path: Path) -> dict[tuple[str, str], dict]:
    with open(path, newline="") as fh:
        return {(r["cell"], r["seed"]): r for r in csv.DictReader(fh)}


def describe(r: dict) -> str:
    parts = [f"{k} = {r[k]}" for k in ("network.loss", "network.range", "network.latency_ms",
                                       "network.jitter_ms", "failures") if r.get(k)]
    return ", ".join(parts) if parts and parts != ["network.loss = 0.0"] else "ideal link"


def f(x: str) -> float:
    return float(x) if x not in ("", None) else float("nan")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="/tmp/bench-backends")
    p.add_argument("--resume", action="store_true")
    args = p.parse_args()
    out = Path(args.out)
    for backend in ("sim", "emulator"):
        cmd = [sys.executable, "-m", "swarm_emulator.experiments.cli", "sweep", str(HERE / "backends.toml"),
               "--backend", backend, "--out", str(out / backend)]
        subprocess.run(cmd + (["--resume"] if args.resume else []), check=True)
    sim, emu = rows(out / "sim" / "results.csv"), rows(out / "emulator" / "results.csv")
    cells: dict[str, list[tuple[dict, dict]]] = {}
    for key, s in sim.items():
        cells.setdefault(describe(s), []).append((s, emu[key]))
    print("| cell | H_final sim | H_final emulator | rel. diff (mean, max) | t_converged sim / emulator [s] "
          "| delivered / heard sim / emulator | delay sim / emulator [ms] |")
    print("|---|---|---|---|---|---|---|")
    for name, pairs in cells.items():
        rel = [abs(f(e["H_final"]) - f(s["H_final"])) / f(s["H_final"]) for s, e in pairs]
        t = lambda rs: "/".join("-" if r["t_converged"] == "" else f"{f(r['t_converged']):.1f}" for r in rs)  # noqa: E731
        frac = lambda r: f(r["delivered"]) / f(r["received"])  # noqa: E731
        print(f"| {name} | {statistics.mean(f(s['H_final']) for s, _ in pairs):.6g} "
              f"| {statistics.mean(f(e['H_final']) for _, e in pairs):.6g} "
              f"| {statistics.mean(rel):.2e}, {max(rel):.2e} "
              f"| {t([s for s, _ in pairs])} / {t([e for _, e in pairs])} "
              f"| {statistics.mean(frac(s) for s, _ in pairs):.3f} / {statistics.mean(frac(e) for _, e in pairs):.3f} "
              f"| {statistics.mean(f(s['delay_mean_ms']) for s, _ in pairs):.1f} / "
              f"{statistics.mean(f(e['delay_mean_ms']) for _, e in pairs):.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
