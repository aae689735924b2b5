"""``swarm router``: a zenoh router as a Python process (no ``zenohd`` binary is available here).

Multicast scouting and gossip are off and it listens on loopback unless told otherwise. It prints
one line, ``router listening on <endpoint>``, once it accepts connections (the runner waits for
that line), and closes its session on SIGINT/SIGTERM. With a secret directory
(``netmodel.security``) it admits only the users of its password file and enforces its ACL.

Routers given ``connect`` endpoints of other routers form a mesh, as routers on several hosts
do: zenoh routes puts, subscriptions and liveliness tokens across it, so clients of any router
of the mesh talk to each other. Such a router prints its line only once it is linked to a router,
so that a run does not start on half a mesh.

A secured router meshes over ``tls/`` only: it listens on ``tcp/`` for its clients (users and
ACL) and on a ``tls/`` endpoint for other routers, or dials another's ``tls/`` endpoint. Both
ends show the run's router certificate and accept only one signed by the run's CA (mutual TLS),
and the dialling router logs in as the user ``router`` too, which the other's password file
asks of every link (netmodel.security; docs/middleware.md).
"""

from __future__ import annotations

import os
import sys
import threading
import time
from pathlib import Path

import zenoh

from swarm_emulator.netmodel import security, session


MESH_TIMEOUT_S = 20.0


def main(listen: str | list[str] | tuple[str, ...], until_stdin_closes: bool = False,
         connect: list[str] | tuple[str, ...] = (), secure_dir: Path | None = None,
         mesh_timeout_s: float = MESH_TIMEOUT_S) -> int:
    """Route until SIGINT/SIGTERM, or (``until_stdin_closes``) until the parent that holds our
    stdin pipe goes away, however it died: a runner killed with SIGKILL leaves no router.
    ``connect``: give up after ``mesh_timeout_s`` without a link to one of them.
    ``listen``: one endpoint or several (a secured router's ``tcp/`` one for clients and
    ``tls/`` one for routers). ``connect``: other routers to mesh with. ``secure_dir``: admit
    only its users, with its ACL (``security.read_router_secrets``), and mesh over ``tls/`` with
    its certificates."""
    listen = [listen] if isinstance(listen, str) else list(listen)
    for endpoint in [*listen, *connect]:
        session.check_endpoint(endpoint)
    tls = [e for e in [*listen, *connect] if e.startswith("tls/")]
    secure = {}
    if secure_dir is None and tls:
        print(f"router: {tls[0]}: a tls/ endpoint needs --secure-dir (its ca.pem, router.pem and "
              "router.key)", file=sys.stderr)
        return 2
    if secure_dir is not None:
        # a mesh link over tcp/ would be proven by a password alone, which any host given
        # router.cred could replay; over tls/ it is proven by the run's certificate
        plain = [e for e in connect if not e.startswith("tls/")]
        if plain:
            print(f"router: --connect {plain[0]}: a secured router meshes over tls/ only", file=sys.stderr)
            return 2
        try:
            secrets = security.read_router_secrets(secure_dir, tls=bool(tls), joins=bool(connect))
        except security.SecurityError as exc:
            print(f"router: {exc}", file=sys.stderr)
            return 2
        secure = {"passwords_file": secrets.passwords, "access_control": secrets.acl,
                  "tls": secrets.tls, "auth": secrets.login}
    done = session.stop_on_signals()
    if until_stdin_closes:
        threading.Thread(target=_wait_for_eof, args=(sys.stdin.fileno(), done), daemon=True).start()
    try:
        z = zenoh.open(session.config("router", listen=listen, connect=list(connect), **secure))
    except zenoh.ZError as exc:  # a port in use, or a config zenoh refuses (e.g. the ACL)
        print(f"router: cannot start on {', '.join(listen)}: {exc}", file=sys.stderr)
        return 1
    with z:
        deadline = time.monotonic() + mesh_timeout_s
        while connect and not list(z.info.routers_zid()):
            if done.wait(0.01) or time.monotonic() > deadline:
                # a refused certificate or login looks like silence from here
                hint = " (are its ca.pem and router.pem of this run?)" if secure else ""
                print(f"router: no router reached at {', '.join(connect)} within {mesh_timeout_s:g} s{hint}",
                      file=sys.stderr)
                return 1
        print(f"router listening on {' and '.join(listen)}"
              + (f", meshed with {', '.join(connect)}" if connect else "")
              + (f" (users and ACL of {secure_dir}" + (", its certificates on tls/)" if tls else ")")
                 if secure_dir is not None else ""), flush=True)
        while not done.wait(0.5):
            pass
    return 0


def _wait_for_eof(fd: int, done: threading.Event) -> None:
    """Set ``done`` at the end of ``fd``. It reads the raw descriptor: a daemon thread blocked
    in ``sys.stdin.buffer.read()`` holds the buffer's lock, and Python aborts (SIGABRT, "could
    not acquire lock ... at interpreter shutdown") when the process exits for another reason."""
    while os.read(fd, 4096):
        pass
    done.set()
