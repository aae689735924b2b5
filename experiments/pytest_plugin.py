"""pytest fixtures for testing against a real swarm: installed with swarm-emulator, so any
test suite in an environment that has the package gets them (no conftest.py needed; ``-p
no:swarm_emulator`` turns them off).

``zenoh_router``
    A zenoh router on a free loopback port, for the test alone; its value is the endpoint,
    ``"tcp/127.0.0.1:PORT"``. Stopped after the test.

``swarm``
    A factory: ``swarm(scenario, overrides=None, *, relay=None, connect=None, cluster=None)``
    starts an emulated run (``swarm run``: the supervisor and one OS process per robot) in the
    background, on a router of its own (``connect``: an existing router's endpoint instead,
    ``zenoh_router`` say), in a run directory under ``tmp_path``, and returns a
    :class:`SwarmRun` handle at once. ``scenario`` and ``overrides`` are those of
    ``api.simulate``: a built-in name, a TOML path, a dict or a Config, and dotted keys to
    values; ``relay``: True or False, or None for what ``network.transport`` says. Every
    handle is stopped at the end of the test.

    ``cluster``: a Dask scheduler's address (``"tcp://10.0.0.5:8786"``): the robots then run on
    its workers, a router per worker, and the supervisor, its router and the run directory
    here, as ``swarm run --cluster`` (needs the ``cluster`` extra). A whole suite is pointed at a
    cluster without editing its tests by ``pytest --swarm-cluster ADDRESS`` (or ``addopts`` in
    its ini file) or the environment variable ``SWARM_CLUSTER``; the option wins over the
    variable, an empty one means this host, and a run given ``cluster=`` or ``connect=`` goes
    where it says. The suite's cluster is connected to once before any test runs: a bad
    address, a missing extra or a scheduler that does not answer ends the session in one line.

``no_process_left_behind``
    Fails the test (an error at its teardown) if a process it started outlives it, and kills
    such processes. ``zenoh_router`` and ``swarm`` use it; a test that starts processes its own
    way can ask for it too.

A :class:`SwarmRun` has ``run_dir``, ``endpoint`` (its router's; on a cluster the router here,
None until it listens), ``run_id`` (its key space on that router), ``config`` (the resolved
scenario) and ``cluster`` (the scheduler's address, or None), and:

* ``events()``: the events written so far (events.jsonl), each a dict;
* ``wait_started(timeout)``: the supervisor has started the robots (its ``run_start`` event);
* ``wait_converged(timeout)``: the run ended converged (its ``run_end`` event);
* ``wait_lost(robot=None, timeout)``: the supervisor lost a robot (``robot_lost``) or detected
  a failure it injected (``failure_detected``), of ``robot`` if given;
* ``wait_event(name, timeout, **fields)``: the first event of events.jsonl called ``name``
  whose fields have these values, at any time of the run; these waits return the event (a
  dict: ``event``, ``t`` and its fields);
* ``wait_samples(n, timeout)``: the supervisor has sampled the swarm ``n`` times (``n`` rows in
  metrics.csv); returns the ``n``-th row, a dict of metrics.csv's columns to floats (NaN for
  an empty cell). After ``wait_started`` the robots are up, but a test that needs some of the
  run measured (a trajectory before a fault it then causes, say) waits for samples;
* ``pids()``: the pids of the run's processes by name, ``"supervisor"``, ``"robot 0"``...,
  ``"relay 0"``..., ``"fork server"`` (the robots' parent) as the runner records them in
  pids.json, and ``"router"`` for the router
  the handle started (none with ``connect``); the processes started so far, all of them once
  ``wait_started`` returned. pids.json's ``"runner"`` is the test's own process (the runner is
  a thread of it) and is left out. For faults the supervisor has no command for, a signal
  (``os.kill(run.pids()["robot 1"], signal.SIGSTOP)``); a robot killed so, not by
  ``inject(robot, "crash")``, fails the run as it would fail ``swarm run``, and ``result()``
  raises naming it. On a cluster a process on a worker is ``{"host", "worker", "pid"}``, its
  pid one of that host (``os.kill`` reaches it only where the workers run on this machine);
* ``inject(robot, mode)``: tell a robot to ``crash``, ``stop``, ``freeze``, ``silent`` or
  ``resume``, with the very command the supervisor sends for a configured failure, once the
  robot listens for it. The supervisor does not know it was asked: a crash or stop shows as
  ``robot_lost``, a freeze or silence only in how the robot and its neighbours behave;
* ``stop()``: end the run now, cleanly (its processes told to stop; the summary, if the run
  had started, says ``interrupted``);
* ``result(timeout=None)``: wait for the run to end and return it as an ``api.Run``
  (``summary``, ``metrics``, ``events``... DataFrames); raises :class:`SwarmError` with the
  runner's one-line reason if the run failed.

The waits poll the run's files every 50 ms until a deadline; a timeout raises TimeoutError
saying what was awaited, and a run that ended (or failed) before it raises
:class:`SwarmError` at once. Keep emulated runs small: every robot is a process.

Example, a test file of your own::

    import os
    import signal

    import pytest
    import zenoh
    from swarm_emulator.experiments.pytest_plugin import SwarmError
    from swarm_emulator.netmodel import session

    def test_the_swarm_survives_a_crash(swarm):
        run = swarm("fig5_min_variance", {"swarm.n_robots": 3, "run.duration_s": 8,
                                          "environment.resolution": 40})
        run.wait_started(timeout=60)
        run.inject(1, "crash")
        assert run.wait_lost(1, timeout=10)["by"] == "liveliness"
        summary = run.result().summary
        assert 1 not in summary["alive"] and summary["lost"] == [1]

    def test_a_robot_killed_unasked_fails_the_run(swarm):
        run = swarm("fig5_min_variance", {"swarm.n_robots": 3, "run.tolerance": 1e-12})
        run.wait_samples(3, timeout=60)
        os.kill(run.pids()["robot 1"], signal.SIGKILL)
        with pytest.raises(SwarmError, match="robot 1 .* exited unexpectedly"):
            run.result()

    def test_my_client_talks_to_a_router(zenoh_router):
        with zenoh.open(session.config("client", connect=[zenoh_router])) as z:
            assert z.info.routers_zid()

Importing this module (pytest does, in every session of such an environment) loads nothing of
the package, nor zenoh or psutil; the fixtures do, when a test asks for them.
"""

from __future__ import annotations

import csv
import json
import math
import os
import threading
import time
import uuid
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, TypeVar

import pytest

if TYPE_CHECKING:
    from swarm_emulator.experiments import api

INJECT_MODES = ("crash", "stop", "freeze", "silent", "resume")
POLL_S = 0.05
DEFAULT_TIMEOUT_S = 60.0  # a wait's; a robot process starts in a few seconds on a busy machine
STOP_TIMEOUT_S = 60.0  # the runner ends its processes within its grace (5 s a group)

T = TypeVar("T")


class SwarmError(AssertionError):
    """A run of the ``swarm`` fixture failed, or ended before what a wait awaited; one line."""


class SwarmRun:
    """An emulated run going on in the background (see the module docstring)."""

    def __init__(self, cfg: api.Config, run_dir: Path, *, relay: bool | None = None,
                 connect: str | None = None, cluster: str | None = None):
        from swarm_emulator.experiments.run import runner  # loaded when used (module docstring)
        from swarm_emulator.netmodel import session  # loaded when used (module docstring)

        if cluster is not None and connect is not None:
            raise ValueError("connect and cluster: a run on a cluster starts its own routers, one here "
                             "and one per worker; give one of them")
        self.config, self.run_dir, self.cluster = cfg, Path(run_dir), cluster
        self.run_dir.mkdir(parents=True)
        self._client = None
        if cluster is not None:  # before anything starts: a bad address or no answer is one line
            from swarm_emulator.experiments.cluster import connection  # loaded when used (module docstring)

            self._client = connection.connect(cluster, cfg.run.connect_timeout_s, what="cluster")
        self.run_id = f"pytest-{uuid.uuid4().hex[:10]}"
        self._keys = session.Keys(self.run_id)
        # a run of its own on this host gets a router of its own; a cluster's run starts its hub
        self._router = None if connect is not None or cluster is not None else \
            runner.start_local_router(self.run_dir)
        self._router_pid = None if self._router is None else self._router.proc.pid
        # on a cluster: the hub's, once it listens
        self.endpoint = session.check_endpoint(connect) if connect is not None else \
            None if self._router is None else self._router.endpoint
        self._stop = threading.Event()
        self._injected: dict[int, str] = {}
        self._error: str | None = None
        self._stopped = False  # stop() was called
        self._zenoh = None
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._go, args=(relay,), daemon=True,
                                        name=f"swarm run {self.run_id}")
        try:
            self._thread.start()
        except BaseException:
            self._stop_router()
            if self._client is not None:
                self._client.close()
            raise

    def _go(self, relay: bool | None) -> None:
        from swarm_emulator.experiments.run import runner  # loaded when used (module docstring)

        try:
            if self._client is None:
                runner.run(self.config, self.run_dir, connect=self.endpoint, run_id=self.run_id,
                           stop=self._stop, relay=relay, injected=self._injected)
            else:
                from swarm_emulator.experiments.cluster import swarm  # loaded when used (module docstring)

                swarm.run(self.config, self.run_dir, self._client, run_id=self.run_id, stop=self._stop,
                          relay=relay, injected=self._injected, hub=self._hub_listens)
        except KeyboardInterrupt:  # stop(): every process of the run was ended
            pass
        except runner.RunError as exc:
            self._error = str(exc)
        except BaseException as exc:  # noqa: BLE001 - reported by the waits and result()
            self._error = f"{type(exc).__name__}: {exc}"
        finally:
            if self._client is not None:
                self._client.close()

    def _hub_listens(self, endpoint: str) -> None:
        self.endpoint = endpoint  # what inject() puts its commands on

    def __repr__(self) -> str:
        state = "running" if self._thread.is_alive() else "failed" if self._error else "ended"
        where = f" on {self.cluster}" if self.cluster else ""
        return f"SwarmRun({self.run_id}, {self.config.swarm.n_robots} robots{where}, {state}, {self.run_dir})"

    # ---- waiting -------------------------------------------------------------------------

    def events(self) -> list[dict]:
        """The events written so far (events.jsonl), each a dict."""
        from swarm_emulator.supervisor.records import read_events  # loaded when used (module docstring)

        return read_events(self.run_dir / "events.jsonl")

    def _why_over(self) -> str:
        from swarm_emulator.experiments import api  # loaded when used (module docstring)

        if self._error:
            return f"it failed: {self._error}"
        if self._stopped:
            return "it was stopped"
        try:
            return repr(api.Run(self.run_dir))
        except FileNotFoundError:
            return "it ended without a summary"

    def _wait(self, what: str, found: Callable[[], T | None], timeout: float) -> T:
        deadline = time.monotonic() + timeout
        while True:
            over = not self._thread.is_alive()  # before looking: what it wrote last is seen
            if (value := found()) is not None:
                return value
            if over:
                raise SwarmError(f"{what}: the run ended first ({self._why_over()})")
            if time.monotonic() > deadline:
                raise TimeoutError(f"{what}: not within {timeout:g} s (run {self.run_dir})")
            time.sleep(POLL_S)

    def wait_event(self, name: str, timeout: float = DEFAULT_TIMEOUT_S, **fields: Any) -> dict:
        """The first event ``name`` with these ``fields``, once events.jsonl has it."""
        def first():
            return next((e for e in self.events() if e["event"] == name
                         and all(e.get(k) == v for k, v in fields.items())), None)

        shown = ", ".join(f"{k} = {v!r}" for k, v in fields.items())
        return self._wait(f"event {name!r}{f' with {shown}' if shown else ''}", first, timeout)

    def wait_started(self, timeout: float = DEFAULT_TIMEOUT_S) -> dict:
        """The supervisor has started the robots (its ``run_start`` event)."""
        return self._wait("the start of the run (event 'run_start')",
                          lambda: next((e for e in self.events() if e["event"] == "run_start"), None),
                          timeout)

    def wait_converged(self, timeout: float = DEFAULT_TIMEOUT_S) -> dict:
        """The run ended converged (its ``run_end`` event); SwarmError if it ended otherwise."""
        end = self._wait("the run to converge (event 'run_end' with converged = true)",
                         lambda: next((e for e in self.events() if e["event"] == "run_end"), None),
                         timeout)
        if not end.get("converged"):
            why = f"it failed: {end['failed']}" if end.get("failed") else \
                "it was interrupted" if end.get("interrupted") else "out of time"
            raise SwarmError(f"the run ended at t = {end['t']:.1f} s without converging ({why})")
        return end

    def wait_lost(self, robot: int | None = None, timeout: float = DEFAULT_TIMEOUT_S) -> dict:
        """The supervisor lost ``robot`` (any robot if None): a ``robot_lost`` event, or a
        ``failure_detected`` one for a failure of the config."""
        def first():
            return next((e for e in self.events() if e["event"] in ("robot_lost", "failure_detected")
                         and (robot is None or e.get("robot") == robot)), None)

        who = "a robot" if robot is None else f"robot {robot}"
        return self._wait(f"{who} to be lost (event 'robot_lost' or 'failure_detected')", first, timeout)

    def wait_samples(self, n: int, timeout: float = DEFAULT_TIMEOUT_S) -> dict[str, float]:
        """The supervisor's ``n``-th sample (row ``n`` of metrics.csv, a dict of its columns
        to floats), once it is written."""
        if not (isinstance(n, int) and n >= 1):
            raise ValueError(f"n = {n!r}: expected a number of samples >= 1")

        def nth():
            rows = _metrics_rows(self.run_dir / "metrics.csv")
            return rows[n - 1] if len(rows) >= n else None

        return self._wait(f"{n} sample{'s' if n > 1 else ''} of the run (rows of metrics.csv)", nth, timeout)

    # ---- its processes -------------------------------------------------------------------

    def pids(self) -> dict[str, int | dict]:
        """The pids of the run's processes started so far, by name: the handle's router
        (``"router"``, unless ``connect``) and those of pids.json but ``"runner"``, which is
        this process. On a cluster a process on a worker is ``{"host", "worker", "pid"}``, as
        pids.json has it: its pid is one of that host."""
        try:
            recorded = json.loads((self.run_dir / "pids.json").read_text())  # written atomically
        except FileNotFoundError:
            recorded = {}
        recorded.pop("runner", None)
        return {**({"router": self._router_pid} if self._router_pid is not None else {}), **recorded}

    # ---- acting --------------------------------------------------------------------------

    def inject(self, robot: int, mode: str, timeout: float = 10.0) -> None:
        """Put the supervisor's ``mode`` command to ``robot`` on the run's key, once the robot
        listens there (within ``timeout``)."""
        import zenoh  # loaded when used (module docstring)

        from swarm_emulator.netmodel import session, wire  # loaded when used (module docstring)

        if mode not in INJECT_MODES:
            raise ValueError(f"mode {mode!r}: expected one of {', '.join(INJECT_MODES)}")
        if not (isinstance(robot, int) and 0 <= robot < self.config.swarm.n_robots):
            raise ValueError(f"robot {robot!r}: expected an id in 0..{self.config.swarm.n_robots - 1}")
        if not self._thread.is_alive():
            raise SwarmError(f"inject({robot}, {mode!r}): the run is over ({self._why_over()})")
        self._wait("the run's router to listen", lambda: self.endpoint, timeout)  # a cluster's hub
        with self._lock:
            if self._zenoh is None:
                self._zenoh = zenoh.open(session.config(
                    "client", connect=[self.endpoint],
                    connect_timeout_s=self.config.run.connect_timeout_s))
        key = self._keys.cmd(robot)
        publisher = self._zenoh.declare_publisher(key, **session.COMMAND_QOS)
        try:
            self._wait(f"robot {robot} to listen on {key}",
                       lambda: True if publisher.matching_status.matching else None, timeout)
            if mode == "crash":  # before it dies: the runner must not take its death for a failure
                self._injected[robot] = mode
            publisher.put(wire.encode_command(mode, time.time()))
        finally:
            publisher.undeclare()

    def stop(self) -> None:
        """End the run now, cleanly, and the router it started; nothing is left running."""
        if self._thread.is_alive():
            self._stopped = True
            self._stop.set()
        self._thread.join(timeout=STOP_TIMEOUT_S)
        with self._lock:
            if self._zenoh is not None:
                self._zenoh.close()
                self._zenoh = None
        if self._thread.is_alive():
            raise SwarmError(f"the run did not end within {STOP_TIMEOUT_S:g} s of stop() ({self.run_dir})")
        self._stop_router()

    def _stop_router(self) -> None:
        if self._router is not None:
            from swarm_emulator.experiments.run.children import stop_all  # loaded when used (module docstring)

            stop_all([self._router])
            self._router = None

    def result(self, timeout: float | None = None) -> api.Run:
        """Wait for the run to end (by default as long as the runner itself would: the start-up
        timeout and the duration, and a margin); returns it as an ``api.Run``."""
        from swarm_emulator.experiments import api  # loaded when used (module docstring)

        if timeout is None:
            timeout = self.config.run.startup_timeout_s + self.config.run.duration_s + 45.0
        self._thread.join(timeout=timeout)
        if self._thread.is_alive():
            raise TimeoutError(f"the run did not end within {timeout:g} s (run {self.run_dir})")
        if self._error:
            raise SwarmError(f"the run failed: {self._error}")
        try:
            return api.Run(self.run_dir)
        except FileNotFoundError:
            raise SwarmError(f"the run ended without a summary ({self._why_over()})") from None


def _metrics_rows(path: Path) -> list[dict[str, float]]:
    """The complete rows of a metrics.csv being written (a last line without its newline is
    left out), each a dict of column to float, NaN for an empty cell; none before the file is."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return []
    lines = data[: data.rfind(b"\n") + 1].decode().splitlines()
    return [{k: float(v) if v else math.nan for k, v in row.items()} for row in csv.DictReader(lines)]


# ---- where the swarm fixture's runs go -------------------------------------------------

CLUSTER_OPTION, CLUSTER_ENV = "--swarm-cluster", "SWARM_CLUSTER"
_suite_cluster = pytest.StashKey[str | None]()


def pytest_addoption(parser) -> None:
    parser.getgroup("swarm-emulator").addoption(
        CLUSTER_OPTION, metavar="ADDRESS", default=None,
        help="start the runs of the swarm fixture on the Dask cluster whose scheduler is at ADDRESS "
             f"(e.g. tcp://10.0.0.5:8786; default: ${CLUSTER_ENV}, else on this host; an empty "
             "ADDRESS: on this host); a run given cluster= or connect= goes where it says")


def pytest_configure(config) -> None:
    """The suite's cluster, checked once before any test runs: an address that does not parse,
    a missing extra or a scheduler that does not answer stops the session in one line."""
    option = config.getoption("swarm_cluster")
    address, what = (option, CLUSTER_OPTION) if option is not None else (os.environ.get(CLUSTER_ENV), CLUSTER_ENV)
    config.stash[_suite_cluster] = address or None
    if address:
        from swarm_emulator.experiments.cluster import connection  # loaded when asked for (module docstring)

        try:
            connection.connect(address, what=what).close()
        except connection.ClusterError as exc:
            raise pytest.UsageError(str(exc)) from None


# ---- fixtures ---------------------------------------------------------------------------


@pytest.fixture
def no_process_left_behind():
    """Fails the test if a process it started (a router, a supervisor, a robot) outlives it;
    such processes are killed."""
    import psutil  # loaded when used (module docstring)

    me = psutil.Process()
    before = {p.pid for p in me.children(recursive=True)}
    yield
    left = [p for p in me.children(recursive=True) if p.pid not in before]
    gone, alive = psutil.wait_procs(left, timeout=10)
    described = []
    for p in alive:
        try:
            described.append((p.pid, " ".join(p.cmdline())))
            p.kill()
        except psutil.NoSuchProcess:  # gone meanwhile, or a zombie: nothing left to kill
            pass
    psutil.wait_procs(alive, timeout=10)  # and reaped, those that are ours
    assert not alive, f"processes left behind (killed now): {json.dumps(described)}"


@pytest.fixture
def zenoh_router(tmp_path, no_process_left_behind):
    """A zenoh router on a free loopback port for this test; the value is its endpoint."""
    from swarm_emulator.experiments.run import children, runner  # loaded when used (module docstring)

    router = runner.start_local_router(tmp_path / "zenoh-router")
    try:
        yield router.endpoint
    finally:
        children.stop_all([router])


@pytest.fixture
def swarm(request, tmp_path, no_process_left_behind):
    """``swarm(scenario, overrides=None, *, relay=None, connect=None, cluster=None) -> SwarmRun``:
    an emulated run in the background; every one is stopped at the end of the test."""
    handles: list[SwarmRun] = []
    suite = request.config.stash.get(_suite_cluster, None)

    def start(scenario=None, overrides: dict | None = None, *, relay: bool | None = None,
              connect: str | None = None, cluster: str | None = None) -> SwarmRun:
        from swarm_emulator.experiments import api  # loaded when used (module docstring)

        cfg = api.load_scenario(scenario, overrides)
        if cluster is None and connect is None:
            cluster = suite
        handle = SwarmRun(cfg, tmp_path / f"swarm-{len(handles)}", relay=relay, connect=connect,
                          cluster=cluster)
        handles.append(handle)
        return handle

    yield start
    failures = []
    for handle in handles:
        try:
            handle.stop()
        except Exception as exc:  # noqa: BLE001 - stop the others first, then report
            failures.append(exc)
    if failures:
        raise failures[0]
