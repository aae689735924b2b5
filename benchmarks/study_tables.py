"""The tables of docs/studies.md, from the built-in studies' results.csv files.

    swarm sweep topology --out sweeps/topology      # and failures, remark3, safety
    swarm sweep safety --backend emulator --out sweeps/safety-emulator
    python benchmarks/study_tables.py sweeps [--figures DIR]

``--figures DIR``: also the safety study's figure of each backend, DIR/safety-<backend>.png.

Each table cell is the mean over seeds (and the spread, max - min, where it says so).
"""

from __future__ import annotations

import csv
import math
import statistics
import sys
from collections import defaultdict
from pathlib import Path


def read(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def num(text: str) -> float:
    return float(text) if text not in ("", None) else math.nan


def mean(values: list[float]) -> float:
    values = [v for v in values if not math.isnan(v)]
    return statistics.mean(values) if values else math.nan


def table(rows: list[dict], row_keys: list[str], col_key: str, value, fmt="{:.3f}") -> str:
    """A markdown table: one row per combination of ``row_keys``, one column per value of
    ``col_key``, each cell ``value(rows of that cell)``."""
    cols = list(dict.fromkeys(r[col_key] for r in rows))
    groups: dict[tuple, dict[str, list[dict]]] = defaultdict(lambda: defaultdict(list))
    for r in rows:
        groups[tuple(r[k] for k in row_keys)][r[col_key]].append(r)
    head = "| " + " | ".join(row_keys) + " | " + " | ".join(f"{col_key} = {c}" for c in cols) + " |"
    out = [head, "|" + "---|" * (len(row_keys) + len(cols))]
    for key, by_col in groups.items():
        cells = []
        for c in cols:
            v = value(by_col[c]) if by_col.get(c) else math.nan
            cells.append("-" if isinstance(v, float) and math.isnan(v) else fmt.format(v))
        out.append("| " + " | ".join(key) + " | " + " | ".join(cells) + " |")
    return "\n".join(out)


def ratio(a: str, b: str):
    return lambda rs: mean([num(r[a]) / num(r[b]) for r in rs])


def field(name: str):
    return lambda rs: mean([num(r[name]) for r in rs])


def converged(rs: list[dict]) -> str:
    return f"{sum(r['converged'] == 'True' for r in rs)}/{len(rs)}"


def main(root: Path, figures: Path | None = None) -> None:
    if (root / "topology" / "results.csv").exists():
        rows = read(root / "topology" / "results.csv")
        for latency in dict.fromkeys(r["network.latency_ms"] for r in rows):
            part = [r for r in rows if r["network.latency_ms"] == latency]
            print(f"\n### topology: H_final / H_ref, latency {latency} ms (+ 10 ms jitter)\n")
            print(table(part, ["control.alpha", "network.loss"], "network.range", ratio("H_final", "H_ref")))
        print("\n### topology: runs converged\n")
        print(table(rows, ["control.alpha", "network.latency_ms", "network.loss"], "network.range",
                    converged, "{}"))
    if (root / "failures" / "results.csv").exists():
        rows = read(root / "failures" / "results.csv")
        for title, value, fmt in (
                ("H_final / H_opt_n (the failure-free optimum found for that many robots)",
                 ratio("H_final", "H_opt_n"), "{:.4f}"),
                ("recovery_H_s: seconds after the last crash until H stays within 1 % of its final value",
                 field("recovery_H_s"), "{:.1f}"),
                ("recovery_s: seconds after the last crash until converged (runs that converged)",
                 field("recovery_s"), "{:.1f}"),
                ("runs converged", converged, "{}")):
            print(f"\n### failures: {title}\n")
            print(table(rows, ["failures"], "control.alpha", value, fmt))
    if (root / "remark3" / "results.csv").exists():
        rows = read(root / "remark3" / "results.csv")
        disk = [r for r in rows if r["network.topology"] == "disk"]
        knn = [r for r in rows if r["network.topology"] == "knn"]
        print("\n### remark 3: H_final / H_ref against the range\n")
        print(table(disk, ["control.alpha"], "network.range", ratio("H_final", "H_ref")))
        print("\n### remark 3: H_final / H_ref against the number of nearest neighbours heard\n")
        print(table(knn, ["control.alpha"], "network.k", ratio("H_final", "H_ref")))
    for name in ("safety", "safety-emulator"):
        if (root / name / "results.csv").exists():
            safety(read(root / name / "results.csv"), "emulator" if name.endswith("emulator") else "sim", figures)


def safety_filter(r: dict) -> str:
    """A safety study row's filter: none, barrier or age-aware."""
    if r["safety.filter"] == "none":
        return "none"
    return "age-aware" if r.get("safety.age_aware") == "True" else "barrier"


FILTERS = ("none", "barrier", "age-aware")


def safety_figure(rows: list[dict], backend: str, path: Path) -> None:
    """Per regime (a column), collisions and the least distance / 2 radius against the network
    (one group of bars each), a bar per filter: the mean over seeds, the least for distance."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    regimes = [(name, n) for name, n in (("consensus", "20"), ("crowded", "50"))
               if any(r["swarm.n_robots"] == n for r in rows)]
    fig, axes = plt.subplots(2, len(regimes), figsize=(6.5 * len(regimes), 6.5), squeeze=False)
    for col, (name, n) in enumerate(regimes):
        part = [r for r in rows if r["swarm.n_robots"] == n]
        nets = list(dict.fromkeys(r["network"] for r in part))
        radius = num(part[0]["swarm.radius"])
        for k, f in enumerate(FILTERS):
            by = [[r for r in part if r["network"] == net and r["filter"] == f] for net in nets]
            x = [i + (k - 1) * 0.27 for i in range(len(nets))]
            axes[0, col].bar(x, [mean([num(r["collisions"]) for r in b]) for b in by], 0.27, label=f)
            axes[1, col].bar(x, [min(num(r["min_distance"]) for r in b) / (2 * radius) for b in by], 0.27, label=f)
        for row, label in ((0, "collisions (mean of seeds)"), (1, "least distance / 2 radius")):
            ax = axes[row, col]
            ax.set_xticks(range(len(nets)), [net.replace(", ", "\n") for net in nets], fontsize=7)
            ax.set_ylabel(label)
        axes[1, col].axhline(1.0, color="k", lw=0.8)
        axes[0, col].set_title(f"{name} ({part[0]['swarm.n_robots']} robots, radius {radius:g}), {backend}")
        axes[0, col].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def safety(rows: list[dict], backend: str, figures: Path | None = None) -> None:
    """Per regime: collisions (mean over seeds), the least distance between centres (the least
    over seeds) and H_final against the no-filter run of the same network and seed."""
    for r in rows:
        r["filter"] = safety_filter(r)
        r["network"] = f"loss {r['network.loss']}, latency {r['network.latency_ms']} ms" + (
            f", staleness {r['network.staleness_s']} s" if r.get("network.staleness_s") else "")
    for regime, n in (("consensus", "20"), ("crowded", "50")):
        part = [r for r in rows if r["swarm.n_robots"] == n]
        if not part:
            continue
        none = {(r["network"], r["seed"]): num(r["H_final"]) for r in part if r["filter"] == "none"}
        radius = num(part[0]["swarm.radius"])
        print(f"\n### safety, {regime} ({backend}): collisions; seconds in collision (both the mean of "
              f"the seeds)\n")
        print(table(part, ["network"], "filter", lambda rs: "{:.1f}; {:.1f} s".format(
            mean([num(r["collisions"]) for r in rs]), mean([num(r["time_in_collision_s"]) for r in rs])), "{}"))
        print(f"\n### safety, {regime} ({backend}): the least distance between centres / 2 radius (the "
              f"least of the seeds); H_final / H_final without a filter (the mean)\n")
        print(table(part, ["network"], "filter", lambda rs: "{:.2f}; {:.3f}".format(
            min(num(r["min_distance"]) for r in rs) / (2 * radius),
            mean([num(r["H_final"]) / none[r["network"], r["seed"]] for r in rs])), "{}"))
    if figures is not None:
        safety_figure(rows, backend, figures / f"safety-{backend}.png")


if __name__ == "__main__":
    args = sys.argv[1:]
    figures = Path(args[args.index("--figures") + 1]) if "--figures" in args else None
    if figures is not None:
        del args[args.index("--figures"):args.index("--figures") + 2]
    main(Path(args[0] if args else "sweeps"), figures)
