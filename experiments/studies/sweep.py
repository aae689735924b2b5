"""``swarm sweep SWEEP.toml``: a grid of scenarios times seeds, each a full run in its own run
directory, one row per (cell, seed) in ``results.csv``.

A sweep file::

    base = "fig5_min_variance"   # a built-in scenario, or a scenario file relative to this one
    seeds = [0, 1, 2]            # every cell runs once per seed (swarm.seed)
    [set]                        # overrides for every cell (dotted keys, TOML values)
    "run.duration_s" = 30
    [grid]                       # the cartesian product of these lists
    "network.loss" = [0.0, 0.3, 0.6]
    "network.range" = [0.2, 0.4, 1.0]

``[[grid]]`` (an array of tables) is the union of several products, for axes that only make
sense together (``network.range`` with the disk topology, ``network.k`` with k-nearest). Any
config key can be an axis, ``failures`` included.

Each row also has ``H_ref``: H_final of the full-knowledge simulation of the same scenario (the
same start and failures, every robot hearing every other at once), so ``H_final / H_ref`` is
what the network cost; and ``H_opt_n``: H_final of a failure-free full-knowledge simulation of
as many robots as survived, the optimum for that many. Both are computed once per distinct
scenario and kept under ``DIR/refs``.

Rows are appended as runs finish, so nothing measured is lost when a sweep is interrupted;
``--resume`` keeps the finished rows, redoes runs whose row is missing (a half-written run
directory is replaced) and finally rewrites ``results.csv`` in cell order.

The cells run through an executor, which yields each row as its run ends: :class:`Local`
runs them here, ``jobs`` at a time; ``cluster.sweep.Cluster`` (``--cluster ADDRESS``) runs each
(cell, seed) as a task on a Dask cluster. The rows, their columns and the resume rules are the
same whichever runs them; this module knows nothing of the cluster.
"""

from __future__ import annotations

import concurrent.futures as cf
import csv
import dataclasses
import hashlib
import itertools
import math
import multiprocessing
import os
import shutil
import signal
import threading
import uuid
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from swarm_emulator.agent import laws
from swarm_emulator.experiments import config as config_mod
from swarm_emulator.experiments.run import runner, sim
from swarm_emulator.netmodel.settings import NetworkConfig
from swarm_emulator.supervisor.records import CsvLog, read_metrics, read_summary

BACKENDS = ("sim", "emulator")
OUTCOMES = (
    "converged", "t_converged", "H_initial", "H_final", "H_ref", "H_opt_n", "n_alive",
    "sent", "received", "delivered", "dropped_loss", "dropped_range", "message_bytes",
    "message_bytes_per_robot_s", "collisions", "min_distance", "time_in_collision_s", "delay_mean_ms",
    "delay_p99_ms", "late_ticks", "refused", "law_errors", "fidelity", "fidelity_reasons",
    "detection_latency_mean_s", "detection_latency_max_s", "recovery_s",
    "recovery_H_s",
)
RECOVERED = 0.01  # recovery_H_s: H back within this fraction of its final value, for good
STUDIES = "swarm_emulator.experiments.studies"  # the built-in sweep files
ID_COLUMNS = ("cell", "seed", "backend", "run_dir")
REMOTE_COLUMNS = ("host", "path")  # where a run directory kept on another host is


class SweepError(config_mod.ConfigError):
    """A bad sweep file or directory; one line that names the key or path."""


class CellFailed(RuntimeError):
    """An emulated run of the sweep failed; one line that names the cell and why."""


@dataclass(frozen=True)
class Sweep:
    base: Path
    seeds: tuple[int, ...]
    set: dict[str, Any] = field(default_factory=dict)
    grids: tuple[dict[str, list], ...] = ({},)  # each a cartesian product; their union

    @property
    def keys(self) -> list[str]:
        """Every grid axis, in the order first written."""
        return list(dict.fromkeys(k for g in self.grids for k in g))


@dataclass(frozen=True)
class Cell:
    index: int
    values: dict[str, Any]  # grid key -> value
    seed: int

    @property
    def name(self) -> str:
        return f"cell-{self.index:04d}-seed-{self.seed}"


def builtin_studies() -> list[str]:
    return config_mod.shipped(STUDIES)


def sweep_path(text: str) -> Path:
    """A sweep file, or the name of a built-in study (``topology``, ``failures``, ``remark3``, ``estimator``, ``adaptive``)."""
    try:
        return config_mod.named_file(text, STUDIES, "sweep")
    except config_mod.ConfigError as exc:
        raise SweepError(str(exc)) from None


def load_sweep(path: str | Path) -> Sweep:
    """Read and check a sweep file; every problem is one line naming the file and key."""
    path = Path(path)
    return from_dict(config_mod.read_toml(path, "sweep"), str(path), path.parent)


def from_dict(raw: dict[str, Any], where: str = "sweep", relative_to: Path | None = None) -> Sweep:
    """Check a sweep given as a dict of the file's keys (base, seeds, set, grid; ``base`` a
    built-in scenario or a scenario file relative to ``relative_to``, by default the working
    directory), every cell included; every problem is one line starting with ``where`` (the
    file's path, for a file) and naming the key."""
    if not isinstance(raw, dict):
        raise SweepError(f"{where}: expected a table of base, seeds, set, grid")
    unknown = set(raw) - {"base", "seeds", "set", "grid"}
    if unknown:
        raise SweepError(f"{where}: {sorted(map(str, unknown))[0]}: unknown key (known: base, seeds, set, grid)")
    if not isinstance(raw.get("base"), (str, Path)):
        raise SweepError(f"{where}: base: expected a built-in scenario name or a scenario file")
    seeds = raw.get("seeds", [0])
    if not isinstance(seeds, (list, tuple)) or not seeds or not all(
            isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in seeds) \
            or len(set(seeds)) != len(seeds):
        raise SweepError(f"{where}: seeds: expected a non-empty list of distinct integers >= 0")
    overrides = raw.get("set", {})
    if not isinstance(overrides, dict):
        raise SweepError(f"{where}: set: expected a table of dotted keys")
    grids = raw.get("grid", {})
    grids = [grids] if isinstance(grids, dict) else grids
    if not isinstance(grids, (list, tuple)) or not all(isinstance(g, dict) for g in grids):
        raise SweepError(f"{where}: grid: expected a table (or an array of tables) of dotted keys")
    for g in grids:
        for k, v in g.items():
            if not isinstance(v, (list, tuple)) or not v:
                raise SweepError(f"{where}: grid.{k}: expected a non-empty list of values")
    try:
        base = config_mod.scenario_path(raw["base"], relative_to)
    except config_mod.ConfigError as exc:
        raise SweepError(f"{where}: base: {exc}") from None
    sweep = Sweep(base, tuple(seeds), dict(overrides),
                  tuple({k: list(v) for k, v in g.items()} for g in grids) or ({},))
    for cell in expand(sweep):  # every cell must be a valid scenario before anything runs
        try:
            scenario(sweep, cell)
        except config_mod.ConfigError as exc:
            raise SweepError(f"{where}: {cell.name} ({_describe(cell)}): {exc}") from None
    return sweep


def expand(sweep: Sweep) -> list[Cell]:
    """Every (cell, seed) of the sweep: the union of its grids' products, seeds innermost."""
    cells: list[dict[str, Any]] = []
    for grid in sweep.grids:
        keys = list(grid)
        for combo in itertools.product(*(grid[k] for k in keys)):
            values = dict(zip(keys, combo))
            if values not in cells:
                cells.append(values)
    return [Cell(i, values, seed) for i, values in enumerate(cells) for seed in sweep.seeds]


def scenario(sweep: Sweep, cell: Cell) -> config_mod.Config:
    """The config of one (cell, seed): base, then ``[set]``, then the cell's values, then the seed."""
    return config_mod.load(sweep.base, values={**sweep.set, **cell.values, "swarm.seed": cell.seed})


def _describe(cell: Cell) -> str:
    return ", ".join(f"{k} = {v!r}" for k, v in cell.values.items()) or "the base scenario"


# ---- running -------------------------------------------------------------------------------


PROCESSES_PER_CORE = 12  # emulated processes a core carried without a late control tick


def default_jobs(backend: str, n_robots: int = 10) -> int:
    """How many runs at once fit this machine. A simulated run is one busy process: one per
    core. An emulated run is ``n_robots + 2`` processes; two 10-robot runs at once (24
    processes on 2 cores) had no late control tick and about 1 ms more delay than one
    (docs/benchmarks.md, row ``jobs``), while 30 robots alone, each pose its own message,
    already had late ticks (docs/studies.md). So runs are packed at up to PROCESSES_PER_CORE
    processes per core, and at least one runs."""
    cores = max(1, os.cpu_count() or 1)
    if backend == "sim":
        return cores
    return max(1, min(cores, PROCESSES_PER_CORE * cores // (n_robots + 2)))


def figure_columns(sweep: Sweep) -> list[str]:
    """``law.NAME.final`` for each figure the laws of the sweep's cells report (``agent.laws``)."""
    classes = dict.fromkeys(laws.law_class(scenario(sweep, c).control.law) for c in expand(sweep))
    return [f"law.{n}.final" for n in dict.fromkeys(r for cls in classes for r in laws.report_names(cls))]


def largest_swarm(sweep: Sweep) -> int:
    """The most robots any cell of the sweep has."""
    return max(scenario(sweep, c).swarm.n_robots for c in expand(sweep))


class Executor(Protocol):
    """What runs a sweep's cells: ``rows`` runs ``todo`` and yields each row as its run ends
    (:func:`run_config`'s row, its run directory in ``out/runs/<cell name>``); ``columns`` are
    the columns its rows add to the sweep's own (none, or :data:`REMOTE_COLUMNS`)."""

    columns: tuple[str, ...]

    def rows(self, sweep: Sweep, todo: list[Cell], out: Path, backend: str) -> Iterator[dict]: ...


class Local:
    """The cells run on this host, ``jobs`` at a time (None: :func:`default_jobs` for the
    sweep's largest swarm). Simulated runs are CPU-bound Python, so they run in worker
    processes (spawned: never fork a process that may hold a zenoh session), which an
    interruption terminates at once; emulated runs are processes already, driven from
    threads, and an interruption tears them down."""

    columns: tuple[str, ...] = ()

    def __init__(self, jobs: int | None = None, view: str | None = None):
        if jobs is not None and jobs < 1:
            raise SweepError(f"--jobs {jobs}: must be >= 1")
        self.jobs = jobs
        self.view = view  # a live viewer's gRPC URL, for a sweep of one run (swarm sweep --view)

    def rows(self, sweep: Sweep, todo: list[Cell], out: Path, backend: str) -> Iterator[dict]:
        jobs = self.jobs or default_jobs(backend, largest_swarm(sweep))
        if backend == "sim":
            with multiprocessing.get_context("spawn").Pool(jobs, initializer=_ignore_sigint) as pool:
                yield from pool.imap_unordered(_run_cell_args, [(sweep, c, out, backend, None, self.view)
                                                                for c in todo])
            return
        stop = threading.Event()
        with cf.ThreadPoolExecutor(jobs) as pool:
            futures = [pool.submit(run_cell, sweep, c, out, backend, stop, self.view) for c in todo]
            try:
                for future in cf.as_completed(futures):
                    yield future.result()
            except BaseException:
                stop.set()  # the runs in flight end their processes
                pool.shutdown(wait=True, cancel_futures=True)
                raise


def run_sweep(sweep: Sweep, out: Path, backend: str = "sim", executor: Executor | None = None,
              resume: bool = False, progress=None) -> list[dict]:
    """Run every (cell, seed) not yet in ``out/results.csv`` through ``executor`` (default:
    :class:`Local`, as many at once as fit this host); returns all rows in cell order, calling
    ``progress(row)`` as each is written."""
    if backend not in BACKENDS:
        raise SweepError(f"--backend {backend}: expected one of {', '.join(BACKENDS)}")
    executor = Local() if executor is None else executor
    out = Path(out)
    results = out / "results.csv"
    if out.exists() and any(out.iterdir()) and not resume:
        raise SweepError(f"--out {out}: exists and is not empty (use --resume to continue it)")
    (out / "runs").mkdir(parents=True, exist_ok=True)
    kept = read_results(results)
    # the columns of runs kept elsewhere, for as long as a sweep has any
    remote = bool(executor.columns) or (bool(kept) and REMOTE_COLUMNS[0] in kept[0])
    columns = [*sweep.keys, *ID_COLUMNS, *OUTCOMES, *figure_columns(sweep), *(REMOTE_COLUMNS if remote else ())]
    done = {(int(r["cell"]), int(r["seed"])): r for r in kept if r.get("backend") == backend}
    if done:  # rows of an older version may lack columns: one header for all from here on
        _rewrite(results, columns, list(done.values()))
    todo = [c for c in expand(sweep) if (c.index, c.seed) not in done]
    for cell in todo:  # a run directory without its row was cut short: redo it
        shutil.rmtree(out / "runs" / cell.name, ignore_errors=True)
    writer = CsvLog(results, tuple(columns), append=True)  # one row per finished run
    try:
        for row in executor.rows(sweep, todo, out, backend):
            done[(row["cell"], row["seed"])] = row
            writer.row(**_texts(row))
            if progress:
                progress(row)
    finally:
        writer.close()
    rows = [done[(c.index, c.seed)] for c in expand(sweep)]
    _rewrite(results, columns, rows)
    return rows


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle


def _run_cell_args(args: tuple) -> dict:
    return run_cell(*args)


def run_cell(sweep: Sweep, cell: Cell, out: Path, backend: str,
             stop: threading.Event | None = None, view: str | None = None) -> dict:
    """One (cell, seed): its run, its references, its row (``stop`` ends an emulated run;
    ``view``: a live viewer's gRPC URL, streamed the run's recording)."""
    return run_config(scenario(sweep, cell), cell, out, backend, stop, view=view)


def run_config(cfg: config_mod.Config, cell: Cell, out: Path, backend: str,
               stop: threading.Event | None = None, refs: Path | None = None,
               H_ref: float | None = None, view: str | None = None) -> dict:
    """:func:`run_cell` given the cell's resolved config (what a cluster's worker receives: it
    may not have the sweep's files), its run in ``out/runs``, its references cached in
    ``refs`` (default ``out/refs``); ``H_ref``: the cell's, when it was computed elsewhere (a
    cluster's reference task)."""
    run_dir = out / "runs" / cell.name
    run_dir.mkdir(parents=True)
    if backend == "sim":
        summary = sim.simulate(cfg, run_dir, view=view)
    else:
        try:
            summary = runner.run(cfg, run_dir, run_id=f"sweep-{os.getpid()}-{cell.name}", stop=stop,
                                 view=view)
        except runner.RunError as exc:
            raise CellFailed(f"{cell.name} ({_describe(cell)}): {exc}") from None
    refs = out / "refs" if refs is None else refs
    # on an ideal full network a simulated run is its own full-knowledge reference
    if H_ref is None:
        H_ref = reference(cfg, refs)["H_final"] if needs_reference(cfg, backend) else summary["H_final"]
    alive = len(summary["alive"])
    if alive == cfg.swarm.n_robots and not cfg.failures:
        H_opt_n = H_ref
    else:
        H_opt_n = reference(cfg, refs, failures=False, n_robots=alive)["H_final"] if alive else math.nan
    return {**cell.values, "cell": cell.index, "seed": cell.seed, "backend": backend,
            "run_dir": str(run_dir.relative_to(out)), **outcomes(summary, cfg, run_dir),
            "H_ref": H_ref, "H_opt_n": H_opt_n}


def _ideal(net: NetworkConfig) -> bool:
    """Whether every robot hears every other's latest pose at each tick (staleness and polling
    then change nothing but the measured delay)."""
    full = net.topology == "full" or (net.topology == "disk" and net.range is None)
    return full and net.loss == 0 and net.latency_ms == 0 and net.jitter_ms == 0


def needs_reference(cfg: config_mod.Config, backend: str) -> bool:
    """Whether a cell's H_ref takes a simulation of its own (:func:`reference`)."""
    return not (backend == "sim" and _ideal(cfg.network))


def reference_config(cfg: config_mod.Config) -> config_mod.Config:
    """The full-knowledge scenario H_ref is of: ``cfg`` with every robot hearing every other."""
    return dataclasses.replace(cfg, network=NetworkConfig(topology="full"))


def reference_name(ref: config_mod.Config) -> str:
    """A reference run's directory name under ``refs``: its config's hash."""
    return hashlib.sha256(config_mod.dumps(ref).encode()).hexdigest()[:16]


def reference(cfg: config_mod.Config, refs: Path, failures: bool = True,
               n_robots: int | None = None) -> dict:
    """The summary of the full-knowledge simulation of ``cfg`` (every robot hearing every other
    at once), optionally without its failures and with only ``n_robots`` of its robots; cached
    under ``refs`` by its config, so cells that differ only in the network share one."""
    changes: dict[str, Any] = {}
    if not failures:
        changes["failures"] = ()
    if n_robots is not None and n_robots != cfg.swarm.n_robots:
        initial = cfg.swarm.initial if isinstance(cfg.swarm.initial, str) else \
            cfg.swarm.initial[:n_robots]
        changes["swarm"] = dataclasses.replace(cfg.swarm, n_robots=n_robots, initial=initial)
    ref = dataclasses.replace(reference_config(cfg), **changes)
    path = refs / reference_name(ref)
    if (path / "summary.json").exists():
        return read_summary(path)
    # a directory of its own: emulated cells run in threads of one process, and two of them
    # may need the same reference at once
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
    tmp.mkdir(parents=True)
    sim.simulate(ref, tmp)
    try:
        os.replace(tmp, path)
    except OSError:  # another worker made the same reference first: theirs is as good
        shutil.rmtree(tmp, ignore_errors=True)
    return read_summary(path)


def outcomes(summary: dict, cfg: config_mod.Config, run_dir: Path) -> dict:
    """The outcome columns of a run: its summary, and from metrics.csv how long H took after
    the last failure to settle within ``RECOVERED`` of its final value (also when the run did
    not converge by the residual rule)."""
    latencies = [f["latency_s"] for f in summary.get("failures", [])]
    last_failure = max((f.at_s for f in cfg.failures), default=None)
    t_conv = summary["t_converged"]
    recovery_H = None
    if last_failure is not None:
        m = read_metrics(run_dir / "metrics.csv")
        H_final = summary["H_final"]
        outside = np.flatnonzero(~(np.abs(m["H_alpha"] - H_final) <= RECOVERED * abs(H_final)))
        if len(outside) == 0 or outside[-1] + 1 < len(m["t"]):  # else: never settled
            settled = m["t"][outside[-1] + 1] if len(outside) else m["t"][0]
            recovery_H = max(0.0, float(settled) - last_failure)
    return {
        # each figure the law reports (agent.laws), its mean over the robots at the last sample
        **{f"law.{name}.final": v for name, v in summary.get("law_final", {}).items()},
        "converged": summary["converged"], "t_converged": t_conv,
        "H_initial": summary["H_initial"], "H_final": summary["H_final"],
        "n_alive": len(summary["alive"]),
        **{k: summary.get(k) for k in ("sent", "received", "delivered", "dropped_loss", "dropped_range",
                                       "message_bytes", "message_bytes_per_robot_s",
                                       "collisions", "min_distance", "time_in_collision_s",
                                       "delay_mean_ms", "delay_p99_ms", "late_ticks")},
        # messages refused as malformed, foreign or implausible, every kind and reason together
        "refused": sum(n for kind in summary.get("refused", {}).values() for n in kind.values()),
        # ticks whose law raised or returned something unusable, every kind together
        "law_errors": sum(summary.get("law_errors", {}).values()),
        # whether the emulation delivered what was configured (supervisor.fidelity)
        "fidelity": summary.get("fidelity", {}).get("verdict"),
        "fidelity_reasons": "; ".join(summary.get("fidelity", {}).get("reasons", [])),
        "detection_latency_mean_s": sum(latencies) / len(latencies) if latencies else None,
        "detection_latency_max_s": max(latencies, default=None),
        # the survivors' re-convergence: from the last failure to convergence
        "recovery_s": t_conv - last_failure if t_conv is not None and last_failure is not None else None,
        "recovery_H_s": recovery_H,
    }


def _cell_text(v: Any) -> Any:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return ""
    if isinstance(v, list) and all(isinstance(f, dict) and "robots" in f for f in v):
        # a failures list as a grid value: "2 crash @15; 2 crash @20", or "none"
        return "; ".join(f"{len(f['robots'])} {f.get('mode', 'crash')} @{f['at_s']:g}" for f in v) or "none"
    if isinstance(v, (list, dict)):
        return repr(v)
    return v


def read_results(path: Path) -> list[dict]:
    """The complete rows of results.csv (a torn last line is not a row)."""
    if not path.exists():
        return []
    text = path.read_text()
    text = text if text.endswith("\n") else text[: text.rfind("\n") + 1]
    return list(csv.DictReader(text.splitlines()))


def _texts(row: dict) -> dict:
    return {k: _cell_text(v) for k, v in row.items()}


def _rewrite(path: Path, columns: list[str], rows: list[dict]) -> None:
    """results.csv anew, atomically: these rows, in this order, under this header."""
    tmp = path.with_name(f".{path.name}.tmp")
    log = CsvLog(tmp, tuple(columns))
    for row in rows:
        log.row(flush=False, **_texts(row))
    log.close()
    os.replace(tmp, path)
