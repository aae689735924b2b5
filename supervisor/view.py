"""The live view: a run's recording streamed to a rerun viewer while it runs (``--view``).

A viewer is addressed by rerun's gRPC URL, ``rerun+http://HOST:PORT/proxy`` (``rerun+https://``
and ``rerun://`` over TLS). :func:`check_url` refuses anything else in one line naming
``--view``; :func:`unanswered` asks the viewer whether it is there, with a deadline, before a
stream is opened to it; :func:`spawn` starts a viewer on this machine (rerun's native viewer, or
where there is no display its web viewer on 127.0.0.1); :func:`sever` cuts the stream's TCP
connection when the viewer stopped answering. Why each of these exists, measured with rerun
0.41 (docs/middleware.md, "rerun's gRPC stream"):

* a stream opened to a port nobody listens on blocks its ``connect_grpc`` for 5 s, and its
  ``disconnect`` 5 s more: hence the question first;
* a viewer that accepts and never answers (a frozen process, a laptop gone to sleep) makes the
  stream's ``disconnect``, and the interpreter's exit after it, wait forever; shutting the
  stream's socket down makes rerun's client give up at once.
"""

from __future__ import annotations

import os
import shutil
import socket
import ssl
import subprocess
import sys
import time
import urllib.parse
from dataclasses import dataclass
from pathlib import Path

SCHEMES = {"rerun+http": False, "rerun+https": True, "rerun": True}  # scheme -> over TLS
PROBE_S = 2.0  # a viewer that does not answer an HTTP/2 preface within this is taken as gone
SPAWN_S = 20.0  # how long a spawned viewer may take to listen
# The HTTP/2 client preface; a gRPC server answers it with a SETTINGS frame (gRPC's first step).
PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n"


class ViewError(ValueError):
    """A --view value that does not parse, or a viewer that cannot be started: one line."""


def check_url(url: str) -> str:
    """``url`` if it is a rerun gRPC URL with host and port, else a ViewError naming --view."""
    parts = urllib.parse.urlsplit(url)
    try:
        port = parts.port
    except ValueError:
        port = None
    if parts.scheme not in SCHEMES or not parts.hostname or port is None or parts.path != "/proxy":
        raise ViewError(f"--view {url!r}: expected rerun's gRPC URL, rerun+http://HOST:PORT/proxy "
                        "(or rerun+https://), e.g. rerun+http://127.0.0.1:9876/proxy")
    return url


def _address(url: str) -> tuple[str, int, bool]:
    parts = urllib.parse.urlsplit(url)
    return parts.hostname, parts.port, SCHEMES[parts.scheme]


def unanswered(url: str, timeout: float = PROBE_S) -> str | None:
    """Why the viewer at ``url`` is not there (refused, unreachable, silent for ``timeout``
    s), or None when it answers as a gRPC server does: it replies to the HTTP/2 preface."""
    host, port, tls = _address(url)
    try:
        with socket.create_connection((host, port), timeout=timeout) as raw:
            sock = raw
            if tls:
                context = ssl.create_default_context()
                context.set_alpn_protocols(["h2"])
                sock = context.wrap_socket(raw, server_hostname=host)
            sock.sendall(PREFACE)
            if not sock.recv(1):
                return "it closed the connection"
    except TimeoutError:
        return f"no answer within {timeout:g} s"
    except OSError as exc:
        return exc.strerror or str(exc)
    return None


def sever(url: str) -> None:
    """Shut down this process's TCP connections to the viewer at ``url``: rerun's client then
    sees its stream severed and stops waiting for the viewer."""
    import psutil  # start-up: only once a viewer stopped answering

    host, port, _ = _address(url)
    ips = {a[4][0] for a in socket.getaddrinfo(host, port, proto=socket.IPPROTO_TCP)}
    for c in psutil.Process().net_connections(kind="tcp"):
        if c.raddr and c.raddr.port == port and c.raddr.ip in ips and c.fd >= 0:
            with socket.socket(fileno=os.dup(c.fd)) as s:
                try:
                    s.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass  # already closed


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def rerun_cli() -> str:
    """The ``rerun`` command of this environment (the one beside this interpreter first)."""
    beside = Path(sys.executable).parent / "rerun"
    found = str(beside) if beside.exists() else shutil.which("rerun")
    if found is None:
        raise ViewError("--view: no rerun command here (it comes with rerun-sdk)")
    return found


@dataclass(frozen=True)
class Viewer:
    """A viewer started by :func:`spawn`: its gRPC URL, its web viewer's address (None for
    the native viewer) and its process (a session of its own: end it with its pid)."""

    url: str
    web: str | None
    pid: int

    def __str__(self) -> str:
        where = "rerun's viewer" if self.web is None else f"rerun's web viewer at {self.web}"
        return f"{where} (pid {self.pid}; it stays open after the run)"


def spawn(files: tuple[Path, ...] = ()) -> Viewer:
    """Start a viewer on this machine, listening on 127.0.0.1 only: rerun's native viewer, or
    where there is no display (no DISPLAY nor WAYLAND_DISPLAY) its web viewer, served over
    HTTP; ``files``: recordings it opens. The viewer outlives the run, as rerun's own
    ``spawn`` does: a user looks at the run once it is over too."""
    from swarm_emulator.netmodel.session import free_port  # start-up: only for --view

    port = free_port()
    url = f"rerun+http://127.0.0.1:{port}/proxy"
    argv = [rerun_cli(), "--bind", "127.0.0.1", "--port", str(port), *map(str, files)]
    web = None
    if has_display():
        argv.append("--expect-data-soon")
    else:
        web_port = free_port()
        argv += ["--serve-web", "--web-viewer-port", str(web_port)]
        web = f"http://127.0.0.1:{web_port}/?url={urllib.parse.quote(url, safe='')}"
    # its own session: neither the run's Ctrl-C nor its teardown ends it
    proc = subprocess.Popen(argv, start_new_session=True, stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + SPAWN_S
    while (why := unanswered(url, timeout=0.5)) is not None:
        if proc.poll() is not None:
            raise ViewError(f"--view: rerun's viewer exited with status {proc.returncode} ({' '.join(argv)})")
        if time.monotonic() > deadline:
            proc.kill()
            raise ViewError(f"--view: rerun's viewer did not listen on {url} within {SPAWN_S:g} s ({why})")
        time.sleep(0.05)
    return Viewer(url, web, proc.pid)


def resolve(view: str | None, who: str) -> str | None:
    """What a command's ``--view`` means, before its run starts: None (no view), a URL the
    viewer at which answers, or, for SPAWN, a viewer started here. A viewer that does not
    answer is one warning line on stderr (the run goes on without it), never an error."""
    if view is None:
        return None
    if view == SPAWN:
        viewer = spawn()
        print(f"{who}: --view: {viewer}", file=sys.stderr)
        return viewer.url
    why = unanswered(check_url(view))
    if why is not None:
        print(f"{who}: --view {view}: no viewer answers there ({why}); the run goes on without "
              "it", file=sys.stderr)
        return None
    return view


SPAWN = ""  # --view given no URL: a viewer started on this machine
