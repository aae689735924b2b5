"""The swarm from Python: for notebooks and scripts, what ``swarm sim``, ``swarm run`` and
``swarm sweep`` do, returning objects instead of printing.

::

    from swarm_emulator.experiments import api

    run = api.simulate("fig5_voronoi", {"swarm.n_robots": 5, "network.loss": 0.3})
    run                                  # Run(sim, /tmp/swarm-run-...: converged at t = ...)
    run.metrics.plot(x="t", y="H_alpha")  # pandas DataFrames of the run's files
    figs = run.plot()                    # {"trajectories": Figure, "cost": Figure}
    run.keep("runs/voronoi-lossy")       # a temporary run directory, kept after all

    emu = api.emulate("fig5_min_variance", {"swarm.n_robots": 4}, out="runs/emu")
    table = api.sweep({"base": "fig5_min_variance", "seeds": [0, 1],
                       "grid": {"network.loss": [0.0, 0.3]}})  # results.csv as a DataFrame

A scenario is what ``swarm sim`` takes and more: a built-in name (``"fig5_voronoi"``), a TOML
file (str or Path), a TOML-shaped dict (``{"swarm": {"n_robots": 5}}``), a :class:`Config`,
or None (the default scenario); ``overrides`` set dotted keys to Python values as ``--set``
does (``{"network.loss": 0.3, "control.params.gain": 2.0}``). A bad key or value raises
:class:`ConfigError`, one line naming the key, before anything runs.

Run directories: ``out`` is the directory to create (it must not exist, or be empty; it is
never deleted). Without ``out`` a run goes to a temporary directory owned by its :class:`Run`:
removed by :meth:`Run.close` (or at the end of a ``with`` block), or when the Run is garbage
collected, unless :meth:`Run.keep` moved it somewhere first. The DataFrames a Run has already
loaded stay usable after its directory went. A run that fails leaves a temporary directory
removed too: give ``out`` to keep a failed run's logs.

Importing this module starts nothing and loads neither zenoh, rerun, pandas nor matplotlib:
pandas is imported when a table is first built, matplotlib in :meth:`Run.plot`, zenoh by
:func:`emulate` and :func:`sweep`, Dask only by a call given a ``cluster`` or ``client`` (each
import sits in the function that needs it, for that start-up).
"""

from __future__ import annotations

import functools
import shutil
import sys
import tempfile
import weakref
from pathlib import Path
from typing import TYPE_CHECKING, Any

from swarm_emulator.experiments import config as config_mod
from swarm_emulator.experiments.config import Config, ConfigError
from swarm_emulator.supervisor import fidelity
from swarm_emulator.supervisor.records import outcome, read_events, read_summary

if TYPE_CHECKING:  # only for the annotations: pandas and matplotlib load when used
    import pandas
    from matplotlib.figure import Figure

__all__ = ["Config", "ConfigError", "Run", "emulate", "load_scenario", "simulate", "sweep"]

def load_scenario(scenario: str | Path | dict[str, Any] | Config | None = None,
                  overrides: dict[str, Any] | None = None) -> Config:
    """The resolved, checked config of ``scenario`` (a built-in name, a TOML path, a
    TOML-shaped dict, a Config or None for the default) with ``overrides`` (dotted keys to
    values) applied; a bad key or value raises :class:`ConfigError` naming it."""
    if overrides is not None and not isinstance(overrides, dict):
        raise TypeError(f"overrides: expected a dict of dotted keys to values, got {type(overrides).__name__}")
    if isinstance(scenario, Config):
        return scenario if not overrides else config_mod.load(config_mod.to_dict(scenario), values=overrides)
    if isinstance(scenario, (str, Path)):
        return config_mod.load(config_mod.scenario_path(scenario), values=overrides)
    if scenario is None or isinstance(scenario, dict):
        return config_mod.load(scenario, values=overrides)
    raise TypeError(f"scenario: expected a built-in name, a TOML path, a dict or a Config, "
                    f"got {type(scenario).__name__}")


def simulate(scenario: str | Path | dict[str, Any] | Config | None = None,
             overrides: dict[str, Any] | None = None, out: str | Path | None = None, *,
             view: str | None = None) -> Run:
    """Run the scenario on the simulated clock (``swarm sim``); returns the finished Run.
    ``out``: the run directory to create (None: a temporary one, see the module docstring);
    ``view``: watch it live in rerun, as ``swarm sim --view``: a viewer's gRPC URL
    (``"rerun+http://HOST:PORT/proxy"``), ``""`` for a viewer started here, or None. A URL that
    does not parse is a ValueError naming ``view``; a viewer that does not answer costs a warning
    line, and the run goes on (recording.rrd is written either way)."""
    from swarm_emulator.experiments.run import sim  # start-up: see the module docstring

    cfg = load_scenario(scenario, overrides)
    url = _view(view, "api.simulate")
    with _new_run_dir(out) as run_dir:
        sim.simulate(cfg, run_dir, view=url)
        return Run._made(run_dir, temporary=out is None)


def _view(view: str | None, who: str) -> str | None:
    """``view=`` of :func:`simulate` and :func:`emulate` resolved before the run starts, as the
    command line's ``--view`` is."""
    if view is None:
        return None
    from swarm_emulator.supervisor import view as view_mod  # start-up: only when viewed

    try:
        return view_mod.resolve(view, who)
    except view_mod.ViewError as exc:
        raise ValueError(str(exc).removeprefix("--")) from None  # "view 'URL': ..."


def emulate(scenario: str | Path | dict[str, Any] | Config | None = None,
            overrides: dict[str, Any] | None = None, out: str | Path | None = None, *,
            routers: int = 1, relay: bool | None = None, secure: bool = False,
            connect: str | None = None, cluster: str | None = None, view: str | None = None) -> Run:
    """Run the scenario with one OS process per robot (``swarm run``, without its progress
    line); returns the finished Run. ``routers``, ``secure``, ``connect``, ``cluster``, ``view``:
    as the options of ``swarm run`` (``cluster``: the Dask scheduler's address, ``"tcp://host:8786"``;
    the robots run on its workers, the supervisor and the run directory here; needs the
    ``cluster`` extra; ``view``: as :func:`simulate`'s); ``relay``: True or False, or None for what ``network.transport`` says. A
    part of the run that fails raises ``run.children.RunError`` (one line naming the process);
    Ctrl-C ends every process of the run and raises KeyboardInterrupt."""
    from swarm_emulator.experiments.run import runner  # start-up: loads zenoh

    cfg = load_scenario(scenario, overrides)
    if routers < 1 or (connect is not None and routers != 1):
        raise ValueError(f"routers = {routers}: must be >= 1, and 1 with connect")
    if secure and connect is not None:
        raise ValueError("secure: the run starts its own routers with fresh secrets, so no connect")
    if cluster is not None and (connect is not None or routers != 1):
        raise ValueError("cluster: a run on a cluster starts a router per worker and one here, so no "
                         "connect or routers")
    if cluster is None:
        url = _view(view, "api.emulate")
        with _new_run_dir(out) as run_dir:
            runner.run(cfg, run_dir, connect=connect, routers=routers, secure=secure, relay=relay, view=url)
            return Run._made(run_dir, temporary=out is None)
    from swarm_emulator.experiments.cluster import connection, swarm  # start-up: imports Dask when used

    # before the run directory is made: a bad address, no extra or no answer is one line
    client = connection.connect(cluster, cfg.run.connect_timeout_s, what="cluster")
    try:
        url = _view(view, "api.emulate")
        with _new_run_dir(out) as run_dir:
            swarm.run(cfg, run_dir, client, relay=relay, secure=secure, view=url)
            return Run._made(run_dir, temporary=out is None)
    finally:
        client.close()


def sweep(spec: str | Path | dict[str, Any], backend: str = "sim", jobs: int | None = None,
          out: str | Path | None = None, resume: bool = False, client=None,
          keep_remote: str | Path | None = None, cluster: str | None = None) -> pandas.DataFrame:
    """Run a sweep (``swarm sweep``, without its figures) and return its results.csv as a
    DataFrame, one row per (cell, seed): numbers as numbers, true/false as bool, empty cells
    NaN. ``spec``: a sweep file, a built-in study's name, or a dict of a sweep file's keys
    (``base``, ``seeds``, ``set``, ``grid``; ``base`` a built-in scenario or a scenario file
    relative to the working directory).

    ``out``: the sweep directory (``resume`` continues one). With ``out`` the ``run_dir``
    column is each run's absolute path (``Run(row.run_dir)`` opens it); without, the sweep
    runs in a temporary directory removed before this returns, so the table is all that is
    kept and ``run_dir`` is None. An emulated run that fails raises ``studies.sweep.CellFailed``.

    ``cluster``: the address of a Dask scheduler (``"tcp://host:8786"``, as ``swarm sweep
    --cluster``): each (cell, seed) is then a task on that cluster, ``jobs`` does not apply, and
    the run directories come back into ``out`` (experiments/cluster/sweep.py; needs the
    ``cluster`` extra). It is connected to before anything is made, so a bad address, a missing
    extra or a scheduler that does not answer is one line. ``client``: instead of ``cluster``, a
    ``distributed.Client`` of yours (one of a ``SLURMCluster``, or with a ``Security`` of its
    own), left open. ``keep_remote``: on a cluster, each run directory stays on its worker under
    this directory instead, the table's ``host`` and ``path`` say where, and ``run_dir`` is None."""
    from swarm_emulator.experiments.studies import sweep as sweep_mod  # start-up: loads zenoh

    if backend not in sweep_mod.BACKENDS:
        raise ValueError(f"backend {backend!r}: expected one of {', '.join(sweep_mod.BACKENDS)}")
    if jobs is not None and jobs < 1:
        raise ValueError(f"jobs = {jobs}: must be >= 1")
    if client is not None and cluster is not None:
        raise ValueError("cluster and client: give one (cluster: a scheduler's address; client: a distributed.Client)")
    on_cluster = client is not None or cluster is not None
    if jobs is not None and on_cluster:
        raise sweep_mod.SweepError("--jobs: not with --cluster (the workers' threads and resources decide)")
    if keep_remote is not None and not on_cluster:
        raise sweep_mod.SweepError("--keep-remote: only with --cluster (a local run directory is already here)")
    if isinstance(spec, dict):
        plan = sweep_mod.from_dict(spec)
    elif isinstance(spec, (str, Path)):
        plan = sweep_mod.load_sweep(sweep_mod.sweep_path(str(spec)))
    else:
        raise TypeError(f"spec: expected a sweep file, a built-in study or a dict, got {type(spec).__name__}")
    if resume and out is None:
        raise ValueError("resume continues the sweep in out: give out")
    if out is not None and not resume:
        _refuse_used(Path(out))
    if cluster is not None:
        from swarm_emulator.experiments.cluster import connection  # start-up: imports Dask when used

        client = connection.connect(cluster, what="cluster")
    if on_cluster:
        from swarm_emulator.experiments.cluster.sweep import Cluster  # start-up: imports Dask when used

        executor = Cluster(client, None if keep_remote is None else str(keep_remote))
    else:
        executor = sweep_mod.Local(jobs)
    where = Path(tempfile.mkdtemp(prefix="swarm-sweep-")) if out is None else Path(out)
    try:
        sweep_mod.run_sweep(plan, where, backend, executor, resume)
        table = _read_csv(where / "results.csv")
    finally:
        if out is None:
            shutil.rmtree(where, ignore_errors=True)
        if cluster is not None:  # ours; a client given is the caller's
            client.close()
    local = out is not None and keep_remote is None
    table["run_dir"] = [str((where / d).resolve()) for d in table["run_dir"]] if local else None
    return table


class Run:
    """A finished run directory of either backend: ``Run(path)`` opens one (``swarm run`` or
    ``swarm sim`` wrote it, or a sweep's ``run_dir``); :func:`simulate` and :func:`emulate`
    return one.

    * ``run_dir``: the directory; ``summary``: summary.json as a dict; ``config``: the resolved
      :class:`Config` (its config.toml);
    * ``metrics``, ``trajectories``, ``events``: pandas DataFrames of the run's files, loaded
      at first use and kept (see each);
    * :meth:`plot`: the run's figures; :meth:`view`: its recording in rerun's viewer;
      :meth:`close`, :meth:`keep`: a temporary directory's fate.
    """

    def __init__(self, run_dir: str | Path):
        self.run_dir = Path(run_dir)
        if not (self.run_dir / "summary.json").is_file():
            raise FileNotFoundError(f"{self.run_dir}: not a finished run directory (no summary.json)")
        self.summary: dict = read_summary(self.run_dir)
        self._remove: weakref.finalize | None = None

    @classmethod
    def _made(cls, run_dir: Path, temporary: bool) -> Run:
        run = cls(run_dir)
        if temporary:
            run._remove = weakref.finalize(run, shutil.rmtree, str(run_dir), ignore_errors=True)
        return run

    @property
    def temporary(self) -> bool:
        """Whether the run directory is removed with this object (see :meth:`keep`)."""
        return self._remove is not None and self._remove.alive

    def close(self) -> None:
        """Remove the run directory if it is a temporary one (never a directory given as
        ``out`` or opened with ``Run(path)``)."""
        if self._remove is not None:
            self._remove()

    def __enter__(self) -> Run:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def keep(self, path: str | Path) -> Path:
        """Move a temporary run directory to ``path`` (which must not exist, or be empty) and
        keep it there; returns the new ``run_dir``."""
        if not self.temporary:
            raise ValueError(f"{self.run_dir}: not a temporary run directory (it is kept already)")
        target = Path(path)
        _refuse_used(target)
        if target.exists():
            target.rmdir()
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.move(str(self.run_dir), str(target))
        self._remove.detach()
        self.run_dir = target
        return target

    def _file(self, name: str) -> Path:
        if not self.run_dir.is_dir():
            raise FileNotFoundError(f"{self.run_dir}: the run directory was removed (close(), or "
                                    "its Run was collected); keep(path) or out= keeps one")
        return self.run_dir / name

    @functools.cached_property
    def config(self) -> Config:
        """The run's resolved config, as its processes read it."""
        return config_mod.load(self._file("config.toml"))

    @functools.cached_property
    def metrics(self) -> pandas.DataFrame:
        """metrics.csv: one row per supervisor sample (``t``, ``H_alpha``, ``n_alive``,
        ``max_speed``, ``max_residual``, message counts, delays in ms); numbers exactly as
        written, an empty cell NaN."""
        return _read_csv(self._file("metrics.csv"))

    @functools.cached_property
    def trajectories(self) -> pandas.DataFrame:
        """trajectories.csv: one row per robot and sample, ``t``, ``id``, ``x``, ``y`` and
        ``neighbors``, the ids the robot used in its last control step as a tuple of ints
        (rows with the same set share one tuple)."""
        listings: dict[str, tuple[int, ...]] = {}

        def ids(text: str) -> tuple[int, ...]:
            if text not in listings:
                listings[text] = tuple(int(j) for j in text.split())
            return listings[text]

        return _read_csv(self._file("trajectories.csv"), converters={"neighbors": ids})

    @functools.cached_property
    def events(self) -> pandas.DataFrame:
        """events.jsonl: one row per event in order, columns ``event``, ``t`` and every field
        any event has (NaN where an event lacks it)."""
        import pandas as pd  # start-up: see the module docstring

        rows = read_events(self._file("events.jsonl"))
        return pd.DataFrame(rows) if rows else pd.DataFrame(columns=["event", "t"])

    def plot(self) -> dict[str, Figure]:
        """The run's figures, those the CLI saves as PNGs: ``{"trajectories": Figure, "cost":
        Figure}`` (matplotlib Figures of their own, not pyplot's: ``fig.savefig(path)``, or
        ``display(fig)`` in a notebook)."""
        from swarm_emulator.experiments.studies import figures  # start-up: loads matplotlib

        self._file("config.toml")
        return figures.run_figures(self.run_dir, self.config)

    def view(self):
        """Open the run's recording.rrd in rerun: in a notebook, rerun's notebook viewer (with
        the ``rerun-notebook`` package; returns None), else a viewer started on this machine,
        its web viewer on 127.0.0.1 where there is no display (``supervisor.view.spawn``;
        returns that :class:`~swarm_emulator.supervisor.view.Viewer`, its ``web`` address and
        ``pid``, which outlives this Run)."""
        from swarm_emulator.supervisor import view  # start-up: only when viewed

        path = self._file("recording.rrd")
        if _in_notebook():
            try:
                import rerun as rr  # start-up: see the module docstring
                import rerun_notebook  # noqa: F401  (rerun's notebook viewer: a package of its own)
            except ImportError:
                pass
            else:
                rec = rr.RecordingStream("swarm-emulator", recording_id=self.run_dir.name)
                rec.notebook_show()
                rec.log_file_from_path(path)
                return None
        return view.spawn((path,))

    def __repr__(self) -> str:

        s = self.summary
        where = f"{self.run_dir}{' (temporary)' if self.temporary else ''}"
        # an emulated run says how faithfully it ran, as swarm run's last line does
        faithful = f"; {fidelity.describe(s.get('fidelity'))}" if s["kind"] == "emulator" else ""
        return f"Run({s['kind']}, {where}: {outcome(s)}; {len(s['alive'])}/{s['n_robots']} alive{faithful})"


def _in_notebook() -> bool:
    """Whether this runs in a Jupyter kernel (IPython's kernel app is configured)."""
    shell = getattr(sys.modules.get("IPython"), "get_ipython", lambda: None)()
    return shell is not None and "IPKernelApp" in shell.config


class _new_run_dir:
    """The run directory ``out`` (refused if it exists and is not empty) or a temporary one;
    the temporary one is removed again when the block raises."""

    def __init__(self, out: str | Path | None):
        self.temporary = out is None
        if out is None:
            self.path = Path(tempfile.mkdtemp(prefix="swarm-run-"))
        else:
            self.path = Path(out)
            _refuse_used(self.path)
            self.path.mkdir(parents=True, exist_ok=True)

    def __enter__(self) -> Path:
        return self.path

    def __exit__(self, kind, exc, tb) -> None:
        if kind is not None and self.temporary:
            shutil.rmtree(self.path, ignore_errors=True)


def _refuse_used(path: Path) -> None:
    if path.exists() and (not path.is_dir() or any(path.iterdir())):
        raise FileExistsError(f"{path}: exists and is not an empty directory")


def _read_csv(path: Path, **kw) -> pandas.DataFrame:
    """One of our CSV files as a DataFrame: every float exactly as Python reads it back (pandas
    3 parses floats exactly by default and deprecates the option pandas 2 needs for it)."""
    import pandas as pd  # start-up: see the module docstring

    if int(pd.__version__.split(".")[0]) < 3:
        kw["float_precision"] = "round_trip"
    return pd.read_csv(path, **kw)
