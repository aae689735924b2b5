"""Robot processes forked from a pre-imported parent: ``swarm run`` starts in seconds.

A robot started with ``subprocess`` spends ~0.3 s of CPU importing numpy, zenoh and our modules
before it opens its session; a hundred of them queue for two cores for 15-50 s. The fork server
is one process, started by the runner with ``subprocess`` like any other child, that imports
all of that once, opens **no zenoh session**, and forks each robot on request: the child does
``setsid``, points its stdin at /dev/null and its stdout and stderr at ``logs/robot-<i>.log``,
and runs ``swarm agent ARGS`` in-process (:func:`swarm_emulator.experiments.run.processes.dispatch`,
the same code path as the command line). docs/middleware.md has the measurements that make this
safe (a fork after the imports, before any session, opens its own session as a fresh process
does; a fork after a session was opened hangs in ``zenoh.open``) and ``benchmarks/probe_fork.py``
re-measures them.

Each robot is still its own process with its own pid, session and process group, and its
exit status is known: the server is its parent, reaps it, and reports the status (as
``Popen.returncode`` has it: ``-9`` for SIGKILL). The runner holds a :class:`Forked` handle,
``Popen``-like, per robot. Signals to a robot's group also go through the server, which alone
knows whether that pid is still its unreaped child (a reaped pid may belong to someone else).

Protocol: JSON lines. The runner writes to the server's stdin ``{"op": "spawn", "seq": K,
"argv": [...], "log": PATH}`` and ``{"op": "signal", "pid": P, "sig": S}``; the server writes
to its stdout ``{"ev": "up", ...}`` once, then ``{"ev": "spawned", "seq": K, "pid": P}`` (or
``"error"``), ``{"ev": "ready", "pid": P}`` when the robot declared its liveliness token (it
is connected and listening; how the runner paces the start, :func:`pace`) and ``{"ev": "exit",
"pid": P, "rc": RC}``.

No process is left behind: when the server's stdin reaches its end (the runner exited, even by
SIGKILL) or it gets SIGTERM, it ends its robots (SIGTERM to each group, SIGKILL after a grace),
reaps them and exits; each robot also has ``PR_SET_PDEATHSIG`` = SIGTERM, so a server killed
outright takes its robots with it (they exit cleanly, as on Ctrl-C).
"""

from __future__ import annotations

import ctypes
import gc
import json
import os
import selectors
import signal
import subprocess
import sys
import threading
import time
import traceback
from pathlib import Path

GRACE_S = 5.0  # how long the server's own shutdown waits between SIGTERM and SIGKILL
UP_TIMEOUT_S = 60.0  # the imports take ~0.3 s of CPU; a loaded machine is slower
# The exit status of a robot whose fork server died before it: nobody could reap it for us.
EXIT_LOST = 255


# ---- the server --------------------------------------------------------------------------------

def _threads() -> int:
    try:
        return len(os.listdir("/proc/self/task"))
    except OSError:
        return -1


def _prctl(option: int, arg) -> None:
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(option, arg, 0, 0, 0)
    except (OSError, AttributeError):  # not Linux, not glibc
        pass


def _set_pdeathsig(sig: int) -> None:
    """Linux: have the kernel send ``sig`` to this process when its parent dies."""
    _prctl(1, sig)  # PR_SET_PDEATHSIG


def _set_name(name: str) -> None:
    """Linux: the process's name as ps -o comm and top show it (its command line stays the fork
    server's; pids.json says which pid is which robot)."""
    _prctl(15, name.encode()[:15])  # PR_SET_NAME


class Server:
    def __init__(self, parser) -> None:
        self.parser = parser  # the process commands' argparse parser, built once
        self.children: set[int] = set()
        self.stopping = False
        self.out = sys.stdout.fileno()
        self.ready_r, self.ready_w = os.pipe()
        self.wake_r, self.wake_w = os.pipe()
        for fd in (self.ready_r, self.wake_r, self.wake_w):
            os.set_blocking(fd, False)
        signal.set_wakeup_fd(self.wake_w)
        signal.signal(signal.SIGCHLD, lambda *_: None)  # the wakeup fd does the work
        signal.signal(signal.SIGTERM, self._stop)
        signal.signal(signal.SIGINT, self._stop)

    def _stop(self, *_):
        self.stopping = True

    def send(self, **event) -> None:
        data = (json.dumps(event) + "\n").encode()
        try:
            while data:
                data = data[os.write(self.out, data):]
        except OSError:  # the runner is gone: end our robots
            self.stopping = True

    def serve(self) -> int:
        self.sel = sel = selectors.DefaultSelector()
        stdin = sys.stdin.fileno()
        sel.register(stdin, selectors.EVENT_READ, "in")
        sel.register(self.ready_r, selectors.EVENT_READ, "ready")
        sel.register(self.wake_r, selectors.EVENT_READ, "wake")
        buf, ready_buf = b"", b""
        self.send(ev="up", pid=os.getpid(), threads=_threads())
        while not self.stopping:
            for key, _ in sel.select(timeout=1.0):
                if key.data == "in":
                    chunk = os.read(stdin, 65536)
                    if not chunk:  # the runner closed the pipe or died
                        self.stopping = True
                        break
                    buf += chunk
                    while b"\n" in buf:
                        line, buf = buf.split(b"\n", 1)
                        self.request(json.loads(line))
                elif key.data == "ready":
                    ready_buf += _drain(self.ready_r)
                    while b"\n" in ready_buf:
                        line, ready_buf = ready_buf.split(b"\n", 1)
                        self.send(ev="ready", pid=int(line))
                else:
                    _drain(self.wake_r)
            self.reap()
        self.shutdown()
        return 0

    def request(self, req: dict) -> None:
        if req["op"] == "spawn":
            try:
                pid = self.fork(req["argv"], req["log"])
            except OSError as exc:
                self.send(ev="error", seq=req["seq"], why=str(exc))
                return
            self.children.add(pid)
            self.send(ev="spawned", seq=req["seq"], pid=pid)
        elif req["op"] == "signal":
            self.reap()  # a pid reaped here is no longer ours to signal
            if req["pid"] in self.children:
                _signal_group(req["pid"], req["sig"])

    def reap(self) -> None:
        while self.children:
            try:
                pid, status = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:
                return
            if pid == 0:
                return
            self.children.discard(pid)
            self.send(ev="exit", pid=pid, rc=os.waitstatus_to_exitcode(status))

    def shutdown(self) -> None:
        """End every robot still running: SIGTERM, a grace, SIGKILL; reap and report them."""
        for pid in list(self.children):
            _signal_group(pid, signal.SIGTERM)
        deadline = time.monotonic() + GRACE_S
        while self.children and time.monotonic() < deadline:
            self.reap()
            time.sleep(0.02)
        for pid in list(self.children):
            _signal_group(pid, signal.SIGKILL)
        while self.children:
            pid, status = os.waitpid(-1, 0)
            self.children.discard(pid)
            self.send(ev="exit", pid=pid, rc=os.waitstatus_to_exitcode(status))

    def fork(self, argv: list[str], log: str) -> int:
        parent = os.getpid()
        pid = os.fork()
        if pid:
            return pid
        # the child: never return into the server's loop
        rc = 1
        try:
            rc = _child(self.parser, argv, log, parent, self.ready_w,
                        (sys.stdin.fileno(), self.out, self.ready_r, self.wake_r, self.wake_w,
                         self.sel.fileno()))
        except SystemExit as exc:  # argparse, sys.exit in the agent
            rc = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        except BaseException:  # noqa: BLE001  as an uncaught exception ends a python process
            traceback.print_exc()
            rc = 1
        finally:
            for stream in (sys.stdout, sys.stderr):
                try:
                    stream.flush()
                except Exception:  # noqa: BLE001
                    pass
            os._exit(rc)


def _child(parser, argv: list[str], log: str, parent: int, ready_w: int, close: tuple[int, ...]) -> int:
    """A forked robot: its own session, its log as stdout and stderr, the signals of a fresh
    process; then ``swarm agent ARGV`` as the command line runs it."""
    os.setsid()
    signal.set_wakeup_fd(-1)
    signal.signal(signal.SIGCHLD, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    _set_pdeathsig(signal.SIGTERM)
    if os.getppid() != parent:  # the server died before the line above took effect
        return 1
    for fd in close:
        if fd > 2:  # 0, 1 and 2 are replaced below
            os.close(fd)
    fd = os.open(log, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)
    null = os.open(os.devnull, os.O_RDONLY)
    os.dup2(null, 0)
    os.close(null)

    def ready() -> None:
        try:
            os.write(ready_w, f"{os.getpid()}\n".encode())
            os.close(ready_w)
        except OSError:
            pass

    from swarm_emulator.experiments.run import processes  # imported already: serve() did

    args = parser.parse_args(argv)
    if getattr(args, "id", None) is not None:
        _set_name(f"robot {args.id}")
    args.ready = ready
    return processes.dispatch(args)


def _drain(fd: int) -> bytes:
    data = b""
    while True:
        try:
            chunk = os.read(fd, 65536)
        except BlockingIOError:
            return data
        if not chunk:
            return data
        data += chunk


def _signal_group(pid: int, sig: int) -> None:
    try:
        os.killpg(pid, sig)
    except (ProcessLookupError, PermissionError):
        try:
            os.kill(pid, sig)
        except (ProcessLookupError, PermissionError):
            pass


def serve() -> int:
    """The server's main: import what a robot imports, then serve until told to stop."""
    # start-up: everything `swarm agent` imports, here once, not in every robot; none of it
    # opens a zenoh session or starts a thread of zenoh's (numpy's OpenBLAS pool stops at every
    # fork and restarts on its next use) (numpy.random is loaded lazily by numpy; a robot needs
    # it for its initial position, and importing it in each child cost more than the rest of
    # its start but its session). Here, not at the top: the runner imports this module too.
    import msgpack  # noqa: F401
    import numpy  # noqa: F401
    import numpy.random  # noqa: F401
    import zenoh  # noqa: F401

    from swarm_emulator.agent import robot  # noqa: F401
    from swarm_emulator.experiments.run import processes
    from swarm_emulator.netmodel import security  # noqa: F401

    parser = processes.parser()
    # what is imported stays out of the collections of the children: they neither scan nor copy
    # it (start-up measured the same with or without: no collection ran before "ready")
    gc.freeze()
    return Server(parser).serve()


# ---- the runner's side -------------------------------------------------------------------------

class ForkServerError(RuntimeError):
    """The fork server could not start or answer."""


class Forked:
    """A ``subprocess.Popen``-like handle of a robot the fork server forked: ``pid``,
    ``returncode`` (as the server reported it), ``poll()``, ``wait()``, ``send_signal()``
    (to its process group, through the server) and ``kill()``."""

    stdin = None

    def __init__(self, server: "ForkServer", argv: list[str]):
        self.server, self.args = server, argv
        self.pid: int = -1
        self.returncode: int | None = None
        self.ready = False
        self.ready_at: float | None = None  # time.monotonic() of its "ready"
        self._exited = threading.Event()

    def poll(self) -> int | None:
        if self.returncode is None and self.server.dead and not _exists(self.pid):
            self._lost()
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            left = None if deadline is None else deadline - time.monotonic()
            if left is not None and left <= 0:
                raise subprocess.TimeoutExpired(self.args, timeout)
            self._exited.wait(0.05 if left is None else min(left, 0.05))
        return self.returncode

    def send_signal(self, sig: int) -> None:
        """Signal the robot's process group (it leads one)."""
        if self.poll() is None:
            self.server.signal(self.pid, sig)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)

    def _exit(self, rc: int) -> None:
        self.returncode = rc
        self._exited.set()

    def _lost(self) -> None:
        self._exit(EXIT_LOST)


def _exists(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:  # a zombie nobody reaps yet (its parent, the server, is gone: init will)
        return Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()[0] != "Z"
    except (OSError, IndexError):
        return False


class ForkServer:
    """The runner's end of a fork server: start it, fork robots from it, follow their exits."""

    def __init__(self, log: Path):
        """Start the server (its imports run while the caller starts other things);
        :meth:`wait_up` waits for it."""
        self.log = log
        self.dead = False
        self.handles: dict[int, Forked] = {}  # by pid
        self._pending: dict[int, tuple[Forked, threading.Event, list]] = {}  # by seq
        self._seq = 0
        self._lock = threading.Lock()
        self._changed = threading.Condition(self._lock)
        with open(log, "wb") as fh:
            self.proc = subprocess.Popen([sys.executable, "-m", "swarm_emulator.experiments.run.forkserver"],
                                         stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=fh,
                                         start_new_session=True)
        self._up = threading.Event()
        self.info: dict = {}
        self._reader = threading.Thread(target=self._read, daemon=True, name="forkserver-reader")
        self._reader.start()

    def wait_up(self, timeout: float = UP_TIMEOUT_S) -> None:
        """Wait until the server has imported everything; raise :class:`ForkServerError` if it
        does not within ``timeout`` (it is closed then)."""
        if not self._up.wait(timeout) or self.dead:
            self.close()
            raise ForkServerError(f"the fork server did not start within {timeout:g} s: "
                                  f"{last_line(self.log) or 'no output'}")

    # the reader thread: every event the server sends
    def _read(self) -> None:
        for line in self.proc.stdout:
            ev = json.loads(line)
            with self._lock:
                kind = ev["ev"]
                if kind == "up":
                    self.info = ev
                    self._up.set()
                elif kind in ("spawned", "error"):
                    handle, done, result = self._pending.pop(ev["seq"])
                    if kind == "spawned":
                        handle.pid = ev["pid"]
                        self.handles[handle.pid] = handle
                    else:
                        result.append(ev["why"])
                    done.set()
                elif kind == "ready":
                    if (h := self.handles.get(ev["pid"])) is not None:
                        h.ready, h.ready_at = True, time.monotonic()
                elif kind == "exit":
                    if (h := self.handles.get(ev["pid"])) is not None:
                        h._exit(ev["rc"])
                self._changed.notify_all()
        with self._lock:  # the server is gone: no more statuses will come
            self.dead = True
            for handle, done, result in self._pending.values():
                result.append("the fork server exited")
                done.set()
            self._changed.notify_all()
        self._up.set()

    def _send(self, **req) -> bool:
        return self._write(json.dumps(req) + "\n")

    def _write(self, text: str) -> bool:
        try:
            self.proc.stdin.write(text.encode())
            self.proc.stdin.flush()
            return True
        except (OSError, ValueError):  # gone, or closed
            return False

    def spawn(self, argv: list[str], log: Path, timeout: float = 10.0) -> Forked:
        """Fork ``swarm agent ARGV`` (``argv`` without the program) logging to ``log``."""
        return self.spawn_many([(argv, log)], timeout)[0]

    def spawn_many(self, requests: list[tuple[list[str], Path]], timeout: float = 10.0) -> list[Forked]:
        """Fork one robot per ``(argv, log)``: the requests go out together and the answers
        are awaited together (one round trip per robot cost 30 ms on a loaded machine, where
        each of the two processes waits for a core). Raises :class:`ForkServerError` when an
        answer does not come within ``timeout`` seconds of the one before."""
        pending = []
        for argv, log in requests:
            with open(log, "wb"):
                pass  # created (emptied) here, as the spawn path does, so a failure to create is ours
            pending.append((Forked(self, argv), threading.Event(), [], log))
        with self._lock:
            if self.dead:
                raise ForkServerError("the fork server has exited")
            lines = []
            for handle, done, result, log in pending:
                self._seq += 1
                self._pending[self._seq] = (handle, done, result)
                lines.append(json.dumps({"op": "spawn", "seq": self._seq, "argv": handle.args, "log": str(log)}))
        sent = self._write("\n".join(lines) + "\n")
        for handle, done, result, _ in pending:  # each answer within ``timeout`` of the last
            if not sent or not done.wait(timeout) or result:
                raise ForkServerError(f"the fork server could not fork {' '.join(handle.args)}: "
                                      f"{result[0] if result else 'no answer'}")
        return [handle for handle, *_ in pending]

    def signal(self, pid: int, sig: int) -> None:
        if not self._send(op="signal", pid=pid, sig=int(sig)):
            # the server is gone and cannot say whether the pid is still the robot's: it is
            # while it exists (the robot was re-parented; a pid is reused only after a wrap)
            _signal_group(pid, sig)

    def wait_changed(self, timeout: float) -> None:
        """Block until the server reports something (or ``timeout``)."""
        with self._lock:
            self._changed.wait(timeout)

    def close(self, grace: float = GRACE_S + 5.0) -> None:
        """Close its stdin (it ends its robots that are left and exits), wait, SIGKILL."""
        try:
            self.proc.stdin.close()
        except OSError:
            pass
        try:
            self.proc.wait(timeout=grace)
        except subprocess.TimeoutExpired:
            self.kill()
        self._reader.join(timeout=5.0)

    def kill(self) -> None:
        """SIGKILL the server (it stopped answering, stopped or hung); its robots, re-parented,
        get the SIGTERM of their PR_SET_PDEATHSIG, are signalled directly from then on
        (:meth:`signal`) and count as lost once gone (:meth:`Forked.poll`)."""
        _signal_group(self.proc.pid, signal.SIGKILL)
        self.proc.wait()
        self._reader.join(timeout=5.0)  # its stdout ends with it: ``dead`` is set


def pace(server: ForkServer, robots: list[Forked], window: int, check=lambda: None,
         stall_s: float = 10.0) -> int | None:
    """How many robots may be forked now (None: any number, ``window`` 0): wait until fewer
    than ``window`` are starting, i.e. forked but neither ready (their token declared) nor
    exited, calling ``check()`` (it raises to abort) while waiting. A start that made no
    progress for ``stall_s`` seconds ends the wait with one: the robots then start anyway, one
    at a time, and the supervisor's start-up timeout decides."""
    if window <= 0:
        return None
    since = time.monotonic()
    starting = sum(1 for r in robots if not r.ready and r.poll() is None)
    while starting >= window:
        if time.monotonic() - since > stall_s or server.dead:
            return 1
        check()
        server.wait_changed(0.05)
        now_starting = sum(1 for r in robots if not r.ready and r.poll() is None)
        if now_starting < starting:
            since = time.monotonic()
        starting = now_starting
    return window - starting


def last_line(path: Path) -> str:
    """The last non-blank line of a log ("" if it has none or cannot be read)."""
    try:
        lines = [x for x in path.read_text(errors="replace").splitlines() if x.strip()]
    except OSError:
        return ""
    return lines[-1].strip() if lines else ""


if __name__ == "__main__":
    sys.exit(serve())
