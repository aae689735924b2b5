"""``swarm run``: start a router, the supervisor and one process per robot; watch; tear down.

Every child runs in its own session, so it can be ended by its process group, and only the
processes this runner started are ever signalled. The routers, relays and supervisor are
started with ``subprocess`` (fork + exec); the robots are forked by a fork server
(``run.forkserver``: one process, itself started with ``subprocess``, that has imported
what a robot needs and opened no zenoh session), at most ``run.start_window`` of them
connecting at once, which saves each robot its own interpreter start and imports. With
``run.robot_start = "spawn"``, or when the fork server cannot start (a line on stderr says so),
each robot is started with ``subprocess`` too. The runner itself opens no zenoh session: it
follows the run through the supervisor's ``metrics.csv`` and ``events.jsonl``.

With ``secure`` the run's routers admit only the run's own processes, each as its own user
and allowed only its own keys, and mesh over mutual TLS with the run's certificates
(``netmodel.security``); the secrets live in ``RUN_DIR/secrets``.

Every process's pid is in the run directory's ``pids.json`` as soon as it is started (the
runner's own included), so whoever kills the runner can check that nothing was left behind.

The run fails (non-zero exit, a one-line reason naming the process) when the router, the
supervisor or a robot dies in a way the config did not ask for; Ctrl-C stops it cleanly.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

from swarm_emulator.agent.robot import EXIT_WATCHDOG
from swarm_emulator.experiments import config as config_mod
from swarm_emulator.experiments.run import forkserver
from swarm_emulator.experiments.run.children import (FORK_SERVER, Child, RunError, check_children, id_list,
                                                     record_pids, spawn, stop_all, stop_run, swarm_argv,
                                                     wait_for_line, why)
from swarm_emulator.netmodel import security, session
from swarm_emulator.supervisor.records import last_metrics_row, read_summary
from swarm_emulator.supervisor.supervisor import UP_LINE


def start_router(run_dir: Path, endpoint: str, timeout: float = 20.0, mesh: tuple[str, ...] = (),
                 name: str = "router", secure_dir: Path | None = None,
                 mesh_endpoint: str | None = None) -> Child:
    """Start ``swarm router`` (meshed with the routers at ``mesh``) and wait for the
    "listening" line in its log (the event that it accepts connections, and is linked to its
    mesh; a log file rather than a pipe, which could fill and block it). ``secure_dir``: the
    run's secrets (``netmodel.security``), which the router enforces; ``mesh_endpoint``: a
    ``tls/`` endpoint it also listens on, for secured routers to mesh with."""
    log = run_dir / "logs" / f"{name.replace(' ', '-')}.log"
    log.parent.mkdir(parents=True, exist_ok=True)
    secure = [] if secure_dir is None else ["--secure-dir", str(secure_dir)]
    # stdin is a pipe only we hold: if this process dies, even by SIGKILL, the router sees EOF
    also = [] if mesh_endpoint is None else ["--listen", mesh_endpoint]
    argv = swarm_argv("router", "--listen", endpoint, *also, "--until-stdin-closes",
                  *[a for m in mesh for a in ("--connect", m)], *secure)
    child = spawn(name, argv, log, stdin=subprocess.PIPE)
    try:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if b"router listening on" in log.read_bytes():
                child.endpoint, child.mesh_endpoint = endpoint, mesh_endpoint
                return child
            if child.proc.poll() is not None:
                raise RunError(f"router exited with status {child.proc.returncode}: "
                               f"{forkserver.last_line(log)}")
            time.sleep(0.01)
        raise RunError(f"router did not start listening on {endpoint} within {timeout:g} s")
    except BaseException:  # Ctrl-C while waiting included
        stop_all([child])
        raise


def start_local_router(run_dir: Path, attempts: int = 3, mesh: tuple[str, ...] = (),
                       name: str = "router", secure_dir: Path | None = None,
                       mesh_listen: bool = False, host: str = "127.0.0.1") -> Child:
    """A router on a free port of ``host`` (loopback unless told otherwise; and with
    ``mesh_listen`` a ``tls/`` one for other secured routers); another run may take a port
    between our choice and the router's bind, so ports found busy are replaced by others."""
    for attempt in range(attempts):
        tls = f"tls/{host}:{session.free_port(host)}" if mesh_listen else None
        try:
            return start_router(run_dir, f"tcp/{host}:{session.free_port(host)}", mesh=mesh, name=name,
                                secure_dir=secure_dir, mesh_endpoint=tls)
        except RunError as exc:
            if "in use" not in str(exc) or attempt == attempts - 1:
                raise
    raise AssertionError("unreachable")


class Progress:
    """One status line: elapsed, H_alpha, robots alive, messages (redrawn in place on a tty)."""

    def __init__(self, stream=sys.stderr, every: float = 5.0):
        self.stream, self.every = stream, every
        self.tty = stream.isatty()
        self._last = -math.inf

    def show(self, run_dir: Path, started: float) -> None:
        now = time.monotonic()
        if not self.tty and now - self._last < self.every:
            return
        self._last = now
        row = last_metrics_row(run_dir / "metrics.csv")
        if row is None:
            text = f"[{now - started:5.1f} s] starting robots ..."
        else:
            text = (f"[{now - started:5.1f} s] t = {float(row['t']):5.1f} s  H = {float(row['H_alpha']):.6g}"
                    f"  alive {row['n_alive']}  sent {row['sent']}  delivered {row['delivered']}"
                    f"  lost {row['dropped_loss']}  out of range {row['dropped_range']}")
        self.stream.write(("\r\x1b[2K" + text) if self.tty else text + "\n")
        self.stream.flush()

    def done(self) -> None:
        if self.tty:
            self.stream.write("\n")


def run(cfg: config_mod.Config, run_dir: Path, connect: str | None = None,
        progress: Progress | None = None, run_id: str | None = None,
        stop: threading.Event | None = None, routers: int = 1, secure: bool = False,
        relay: bool | None = None, injected: Mapping[int, str] | None = None,
        view: str | None = None) -> dict:
    """Run the scenario with one process per robot; returns summary.json's content.

    Without ``connect`` it starts its own routers: ``routers`` of them, each meshed with the
    first, with robot i a client of router ``i % routers`` and the supervisor of the first, as
    a run spread over that many hosts would be.

    ``secure``: write fresh credentials and the ACL of this run into ``run_dir/secrets`` and
    start the routers with them, each process logging in as its own user (not with ``connect``);
    the routers mesh over mutual TLS with the run's certificates, the first listening on a
    ``tls/`` endpoint the others dial.

    ``relay``: a relay per router (``netmodel.relay``) runs the network model of its router's
    robots and puts each of them only what reaches it; None: as ``network.transport``
    says (:func:`transport`). The choice is
    written into the run's config.toml, which every process reads.

    ``injected``: failures put to robots from outside the supervisor (robot id -> mode, as the
    pytest plugin's ``inject`` does); a robot that crashed on such a command is not a failure
    of the run. Read at every check, so the caller adds to it during the run, before it sends
    the command.

    ``view``: a live viewer's gRPC URL, which the supervisor streams the recording to
    (``supervisor.view``; checked and asked by the caller).

    Raises :class:`RunError` when a part of the run fails, and KeyboardInterrupt on Ctrl-C or
    when ``stop`` is set (how a run in another thread is ended); in every case all processes
    started here are ended before it returns or raises."""
    if secure and connect is not None:
        raise ValueError("a secure run starts its own routers: no connect")
    cfg, relay, run_dir, run_id = prepare(cfg, run_dir, run_id, relay)
    secret_dir = run_dir / "secrets" if secure else None
    if secret_dir is not None:
        security.write_run_secrets(secret_dir, run_id, cfg.swarm.n_robots, relays=routers)
    children: list[Child] = []
    started, launched_at = time.monotonic(), time.time()
    server: forkserver.ForkServer | None = None
    try:
        if cfg.run.robot_start == "fork":  # its imports overlap the router's start
            server = _start_fork_server(run_dir, children)
        if connect is None:
            meshed = secret_dir is not None and routers > 1  # plain routers mesh over their tcp/ one
            first = start_local_router(run_dir, secure_dir=secret_dir, mesh_listen=meshed)
            children.append(first)
            for k in range(1, routers):
                children.append(start_local_router(run_dir, mesh=(first.mesh_endpoint or first.endpoint,),
                                                   name=f"router {k}", secure_dir=secret_dir))
            endpoints = [c.endpoint for c in children if c.endpoint is not None]
            record_pids(run_dir, children)
        else:
            endpoints = [session.check_endpoint(connect)]
        endpoint = endpoints[0]
        conf = str(run_dir / "config.toml")
        for k, ep in enumerate(endpoints if relay else []):
            children.append(start_relay(k, len(endpoints), run_id, ep, conf, run_dir / "logs",
                                        login(secret_dir, security.relay_user(k))))
            record_pids(run_dir, children)
        supervisor = start_supervisor(run_dir, run_id, endpoint, launched_at,
                                      login(secret_dir, security.SUPERVISOR), view)
        children.append(supervisor)
        record_pids(run_dir, children)
        if server is not None:
            server = _fork_server_up(server, children)

        def check() -> None:
            if stop is not None and stop.is_set():
                raise KeyboardInterrupt
            check_children(children, run_dir, injected)
            if supervisor.proc.poll() is not None:
                raise RunError(f"supervisor exited with status {supervisor.proc.returncode} before the "
                               f"robots started: {why(supervisor.log)}")

        # forked robots start once the supervisor is up: its start (imports, session, records)
        # is the run's critical path, and robots that start before it only tick idle and take
        # the CPU from it (measured with the fork server: `git show d1aafe5:docs/benchmarks.md`)
        if server is not None:
            wait_for_line(supervisor.log, UP_LINE.encode(), cfg.run.connect_timeout_s + 30.0, check)

        def agent(i: int) -> tuple[list[str], Path]:
            return (["agent", "--id", str(i), "--run", run_id, "--connect", endpoints[i % len(endpoints)],
                     "--config", conf, *login(secret_dir, security.robot_user(i)),
                     *(["--relay"] if relay else [])],
                    run_dir / "logs" / f"robot-{i}.log")

        def started_some(new: list[Child]) -> None:  # each one joins ``children`` as soon as it exists
            children.extend(new)
            record_pids(run_dir, children)

        robots = start_robots(range(cfg.swarm.n_robots), agent, server, cfg.run.start_window, check,
                              started_some)
        watch(cfg, supervisor, children, robots, run_dir, started, stop, progress, injected)
        return read_summary(run_dir)
    finally:
        stop_run(children, server)


def login(secret_dir: Path | None, user: str) -> list[str]:
    """The arguments a process of a secured run logs in with (none when ``secret_dir`` is None)."""
    return [] if secret_dir is None else ["--credentials", str(security.cred_path(secret_dir, user))]


def prepare(cfg: config_mod.Config, run_dir: Path, run_id: str | None, relay: bool | None
            ) -> tuple[config_mod.Config, bool, Path, str]:
    """What every run does first (here and on a cluster): the transport chosen
    (:func:`transport`), the run directory with ``logs/`` and the resolved ``config.toml``, and
    the run id (``run_id`` or one made from the directory's name)."""
    cfg, relay = transport(cfg, relay)
    run_dir = Path(run_dir)
    (run_dir / "logs").mkdir(parents=True, exist_ok=True)
    config_mod.save(cfg, run_dir / "config.toml")
    # the key space refuses '/', '*', '$', '?', '#': keep the directory's name readable but safe
    run_id = run_id or re.sub(r"[^A-Za-z0-9_-]", "_", f"{run_dir.name}-{uuid.uuid4().hex[:8]}")
    return cfg, relay, run_dir, run_id


def start_supervisor(run_dir: Path, run_id: str, endpoint: str, launched_at: float,
                     login: Sequence[str] = (), view: str | None = None) -> Child:
    """The run's supervisor, a client of ``endpoint``, writing into ``run_dir`` (and streaming
    to the viewer at ``view``)."""
    return spawn("supervisor", swarm_argv("supervisor", "--run", run_id, "--connect", endpoint,
                                       "--config", str(run_dir / "config.toml"), "--out", str(run_dir),
                                       "--launched-at", repr(launched_at), *login,
                                       *(["--view", view] if view else [])),
                  run_dir / "logs" / "supervisor.log")


def start_relay(k: int, relays: int, run_id: str, endpoint: str, conf: str | Path, logs: Path,
                login: Sequence[str] = ()) -> Child:
    """Relay ``k`` of ``relays``, a client of ``endpoint`` (the robots ``id % relays == k``)."""
    return spawn(f"relay {k}", swarm_argv("relay", "--run", run_id, "--connect", endpoint, "--config", str(conf),
                                       "--share", f"{k}/{relays}", *login),
                  logs / f"relay-{k}.log")


def start_robots(ids, agent, server: forkserver.ForkServer | None, window: int, check,
                 started: Callable[[list[Child]], None]) -> list[Child]:
    """Start robots ``ids`` (``agent(i)``: the ``swarm agent`` arguments and log of robot i):
    forked by ``server``, at most ``window`` connecting at once (``forkserver.pace``, calling
    ``check()``, which raises to abort), or each spawned when there is no server. ``started``
    gets every group of new robots as soon as they exist."""
    robots: list[Child] = []
    todo = list(ids)
    while todo:
        if server is None:
            i = todo.pop(0)
            args, log = agent(i)
            new = [spawn(f"robot {i}", swarm_argv(*args), log)]
        else:
            free = forkserver.pace(server, [r.proc for r in robots], window, check)
            batch, todo = (todo, []) if free is None else (todo[:free], todo[free:])
            try:
                handles = server.spawn_many([agent(i) for i in batch])
            except forkserver.ForkServerError as exc:
                raise RunError(f"robots {id_list(batch)}: {exc} (log: {server.log})") from None
            new = [Child(f"robot {i}", h, agent(i)[1]) for i, h in zip(batch, handles)]
        robots += new
        started(new)
    return robots


def watch(cfg: config_mod.Config, supervisor: Child, children: list[Child], robots: list[Child],
          run_dir: Path, started: float, stop: threading.Event | None, progress: Progress | None,
          injected: Mapping[int, str] | None, check=lambda: None) -> None:
    """Follow the run until the supervisor exits, then wait for the robots to exit after its
    stop command; raise :class:`RunError` when a child ends in a way the run does not explain,
    or ``check()`` (called every round; the cluster's hosts) raises it, and KeyboardInterrupt
    when ``stop`` is set. ``children`` and ``robots`` may grow meanwhile."""
    limit = cfg.run.startup_timeout_s + cfg.run.duration_s + 30.0
    while supervisor.proc.poll() is None:
        if stop is not None and stop.is_set():
            raise KeyboardInterrupt
        if time.monotonic() - started > limit:
            raise RunError(f"supervisor did not finish within {limit:g} s")
        try:
            check()
            check_children(children, run_dir, injected)
        except RunError:
            if not _supervisor_gives_up(supervisor, robots, grace=max(2.0, cfg.run.watchdog_s)):
                raise
            break  # its reason is reported below
        if progress:
            progress.show(run_dir, started)
        time.sleep(0.1)
    if progress:
        progress.show(run_dir, started)
        progress.done()
    if supervisor.proc.returncode != 0:
        raise RunError(f"supervisor exited with status {supervisor.proc.returncode}: "
                       f"{why(supervisor.log)}")
    check()
    _wait_robots(robots, run_dir, timeout=cfg.run.watchdog_s + 5.0, injected=injected)


def _start_fork_server(run_dir: Path, children: list[Child]) -> forkserver.ForkServer | None:
    """Start the fork server (None, and a line on stderr, if it cannot be: the robots are then
    started with subprocess); it joins ``children`` as "fork server"."""
    if not hasattr(os, "fork"):
        print("swarm run: no os.fork here; starting each robot with subprocess", file=sys.stderr)
        return None
    log = run_dir / "logs" / "fork-server.log"
    try:
        server = forkserver.ForkServer(log)
    except OSError as exc:
        print(f"swarm run: cannot start the fork server ({exc}); starting each robot with "
              "subprocess", file=sys.stderr)
        return None
    children.append(Child(FORK_SERVER, server.proc, log))
    record_pids(run_dir, children)
    return server


def _fork_server_up(server: forkserver.ForkServer, children: list[Child]) -> forkserver.ForkServer | None:
    """The server once it has imported what a robot needs; None (and a line on stderr) if it
    does not come up: the robots are then started with subprocess."""
    try:
        server.wait_up()
        return server
    except forkserver.ForkServerError as exc:
        print(f"swarm run: {exc}; starting each robot with subprocess", file=sys.stderr)
        children[:] = [c for c in children if c.name != FORK_SERVER]
        return None


def transport(cfg: config_mod.Config, relay: bool | None) -> tuple[config_mod.Config, bool]:
    """The config with ``network.transport`` resolved to "direct" or "relay", and whether that
    is the relay: ``relay`` if given, else the config's choice (``NetworkConfig.relayed``)."""
    if relay is None:
        relay = cfg.network.relayed(cfg.swarm.n_robots)
    net = dataclasses.replace(cfg.network, transport="relay" if relay else "direct")
    return dataclasses.replace(cfg, network=net), relay


def _supervisor_gives_up(supervisor: Child, robots: list[Child], grace: float = 2.0) -> bool:
    """Robots exit by their watchdog when the supervisor fell silent to them (its router gone,
    say); the supervisor then gives up too, and its reason is the one to report. Whether it
    did (non-zero exit within ``grace``) after such a robot exit. The runner gives it
    ``run.watchdog_s``: the robots' watchdogs run from the last heartbeat, up to half a second
    before the router went, the supervisor's from the loss itself, and a loaded machine took
    more than 2 s more to see the supervisor's exit."""
    if not any(c.proc.poll() == EXIT_WATCHDOG for c in robots):
        return False
    try:
        return supervisor.proc.wait(timeout=grace) != 0
    except subprocess.TimeoutExpired:
        return False


def _wait_robots(robots: list[Child], run_dir: Path, timeout: float = 10.0,
                 injected: Mapping[int, str] | None = None) -> None:
    """After the supervisor's stop command every robot should exit by itself, cleanly."""
    deadline = time.monotonic() + timeout
    for c in robots:
        try:
            c.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            raise RunError(f"{c} (pid {c.proc.pid}) did not exit after the stop command") from None
    check_children(robots, run_dir, injected)
