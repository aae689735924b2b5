"""``swarm run``: start a router, the supervisor and one process per robot; watch; tear down.

Every child is started with ``subprocess`` (fork + exec, never a bare fork of a process that
has loaded zenoh) in its own session, so it can be ended by its process group, and only the
processes this runner started are ever signalled. The runner itself opens no zenoh session: it
follows the run through the supervisor's ``metrics.csv`` and ``events.jsonl``.

Every process's pid is in the run directory's ``pids.json`` as soon as it is started (the
runner's own included), so whoever kills the runner can check that nothing was left behind.

The run fails (non-zero exit, a one-line reason naming the process) when the router, the
supervisor or a robot dies in a way the config did not ask for; Ctrl-C stops it cleanly.
"""

from __future__ import annotations

import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

from swarm_emulator.agent.robot import EXIT_WATCHDOG
from swarm_emulator.experiments import config as config_mod
from swarm_emulator.netmodel import session
from swarm_emulator.supervisor.records import last_metrics_row, read_events, read_summary, write_json



class RunError(RuntimeError):
    """The run failed; the message names the process and says why in one line."""


@dataclass
class Child:
    name: str
    proc: subprocess.Popen
    log: Path
    endpoint: str | None = None  # a router's


def _swarm(*args: str) -> list[str]:
    return [sys.executable, "-m", "swarm_emulator.experiments.cli", *args]


def _spawn(name: str, argv: list[str], log: Path, stdin=subprocess.DEVNULL) -> Child:
    with open(log, "wb") as fh:
        proc = subprocess.Popen(argv, stdout=fh, stderr=fh, stdin=stdin, start_new_session=True)
    return Child(name, proc, log)


def _last_line(path: Path) -> str:
    try:
        lines = [x for x in path.read_text(errors="replace").splitlines() if x.strip()]
    except FileNotFoundError:
        return ""
    return lines[-1].strip() if lines else ""


def start_router(run_dir: Path, endpoint: str, timeout: float = 20.0) -> Child:
    """Start ``swarm router`` and wait for the "listening" line in its log (the event that it
    accepts connections; a log file rather than a pipe, which could fill and block it)."""
    log = run_dir / "logs" / "router.log"
    log.parent.mkdir(parents=True, exist_ok=True)
    # stdin is a pipe only we hold: if this process dies, even by SIGKILL, the router sees EOF
    child = _spawn("router", _swarm("router", "--listen", endpoint, "--until-stdin-closes"), log,
                   stdin=subprocess.PIPE)
    try:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if b"router listening on" in log.read_bytes():
                child.endpoint = endpoint
                return child
            if child.proc.poll() is not None:
                raise RunError(f"router exited with status {child.proc.returncode}: {_last_line(log)}")
            time.sleep(0.01)
        raise RunError(f"router did not start listening on {endpoint} within {timeout:g} s")
    except BaseException:  # Ctrl-C while waiting included
        stop_all([child])
        raise


def start_local_router(run_dir: Path, attempts: int = 3) -> Child:
    """A router on a free loopback port; another run may take the port between our choice and
    the router's bind, so a port found busy is replaced by another."""
    for attempt in range(attempts):
        try:
            return start_router(run_dir, f"tcp/127.0.0.1:{session.free_port()}")
        except RunError as exc:
            if "in use" not in str(exc) or attempt == attempts - 1:
                raise
    raise AssertionError("unreachable")


def stop_all(children: list[Child], grace: float = 5.0) -> None:
    """SIGTERM each child's process group, wait up to ``grace`` seconds, then SIGKILL."""
    for c in children:
        _signal_group(c.proc, signal.SIGTERM)
    deadline = time.monotonic() + grace
    for c in children:
        try:
            c.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            _signal_group(c.proc, signal.SIGKILL)
            c.proc.wait()
        if c.proc.stdin:
            c.proc.stdin.close()


def _signal_group(proc: subprocess.Popen, sig: int) -> None:
    """Signal the child's process group if it leads one (our children do), else the child.
    Never after it was reaped: its pid could then belong to someone else."""
    if proc.poll() is not None:
        return
    try:
        if os.getpgid(proc.pid) == proc.pid:
            os.killpg(proc.pid, sig)
        else:
            proc.send_signal(sig)
    except (ProcessLookupError, PermissionError):
        pass  # already gone (a zombie's group may be gone too)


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
        stop: threading.Event | None = None) -> dict:
    """Run the scenario with one process per robot; returns summary.json's content.

    Raises :class:`RunError` when a part of the run fails, and KeyboardInterrupt on Ctrl-C or
    when ``stop`` is set (how a run in another thread is ended); in every case all processes
    started here are ended before it returns or raises."""
    run_dir = Path(run_dir)
    (run_dir / "logs").mkdir(parents=True, exist_ok=True)
    config_mod.save(cfg, run_dir / "config.toml")
    # the key space refuses '/', '*', '$', '?', '#': keep the directory's name readable but safe
    run_id = run_id or re.sub(r"[^A-Za-z0-9_-]", "_", f"{run_dir.name}-{uuid.uuid4().hex[:8]}")
    children: list[Child] = []
    started, launched_at = time.monotonic(), time.time()
    try:
        if connect is None:
            children.append(start_local_router(run_dir))
            endpoint = children[0].endpoint
            _record_pids(run_dir, children)
        else:
            endpoint = session.check_endpoint(connect)
        conf = str(run_dir / "config.toml")
        supervisor = _spawn("supervisor", _swarm("supervisor", "--run", run_id, "--connect", endpoint,
                                                 "--config", conf, "--out", str(run_dir),
                                                 "--launched-at", repr(launched_at)),
                            run_dir / "logs" / "supervisor.log")
        children.append(supervisor)
        _record_pids(run_dir, children)
        robots = []
        for i in range(cfg.swarm.n_robots):  # each one joins ``children`` as soon as it exists
            robots.append(_spawn(f"robot {i}", _swarm("agent", "--id", str(i), "--run", run_id,
                                                      "--connect", endpoint, "--config", conf),
                                 run_dir / "logs" / f"robot-{i}.log"))
            children.append(robots[-1])
            _record_pids(run_dir, children)
        limit = cfg.run.startup_timeout_s + cfg.run.duration_s + 30.0
        while supervisor.proc.poll() is None:
            if stop is not None and stop.is_set():
                raise KeyboardInterrupt
            if time.monotonic() - started > limit:
                raise RunError(f"supervisor did not finish within {limit:g} s")
            try:
                _check_children(children, run_dir)
            except RunError:
                if not _supervisor_gives_up(supervisor, robots):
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
                           f"{_last_line(supervisor.log)}")
        _wait_robots(robots, run_dir, timeout=cfg.run.watchdog_s + 5.0)
        return read_summary(run_dir)
    finally:
        # the router last, so the others can still say goodbye through it
        stop_all([c for c in children if c.name != "router"])
        stop_all([c for c in children if c.name == "router"])


def _record_pids(run_dir: Path, children: list[Child]) -> None:
    write_json(run_dir / "pids.json", {"runner": os.getpid(), **{c.name: c.proc.pid for c in children}})


def _supervisor_gives_up(supervisor: Child, robots: list[Child], grace: float = 2.0) -> bool:
    """Robots exit by their watchdog when the supervisor fell silent to them (its router gone,
    say); the supervisor then gives up too, within a tick or two, and its reason is the one
    to report. Whether it did (non-zero exit within ``grace``) after such a robot exit."""
    if not any(c.proc.poll() == EXIT_WATCHDOG for c in robots):
        return False
    try:
        return supervisor.proc.wait(timeout=grace) != 0
    except subprocess.TimeoutExpired:
        return False


def _check_children(children: list[Child], run_dir: Path) -> None:
    """Raise if any child ended in a way the config's failures do not explain."""
    events = None
    for c in children:
        rc = c.proc.poll()
        if rc is None:
            continue
        if c.name.startswith("robot"):
            events = read_events(run_dir / "events.jsonl") if events is None else events
            mode = {e["robot"]: e["mode"] for e in events if e["event"] == "failure_injected"}.get(
                int(c.name.split()[1]))
            # status 0 is a robot that was told to stop (or signalled): the supervisor records a
            # loss it did not cause; the caller reports a supervisor that gave up first
            if rc == 0 or (mode == "crash" and rc == -signal.SIGKILL):
                continue
        elif c.name == "supervisor":
            continue  # handled by the caller
        raise RunError(f"{c.name} (pid {c.proc.pid}) exited unexpectedly with status {rc}: "
                       f"{_last_line(c.log) or 'no output'} (log: {c.log})")


def _wait_robots(robots: list[Child], run_dir: Path, timeout: float = 10.0) -> None:
    """After the supervisor's stop command every robot should exit by itself, cleanly."""
    deadline = time.monotonic() + timeout
    for c in robots:
        try:
            c.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            raise RunError(f"{c.name} (pid {c.proc.pid}) did not exit after the stop command") from None
    _check_children(robots, run_dir)
