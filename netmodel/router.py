"""``swarm router``: a zenoh router as a Python process (no ``zenohd`` binary is available here).

Multicast scouting and gossip are off and it listens on loopback unless told otherwise. It prints
one line, ``router listening on <endpoint>``, once it accepts connections (the runner waits for
that line), and closes its session on SIGINT/SIGTERM.

Routers given ``connect`` endpoints of other routers form a mesh, as routers on several hosts
do: zenoh routes puts, subscriptions and liveliness tokens across it, so clients of any router
of the mesh talk to each other. Such a router prints its line only once it is linked to a router,
so that a run does not start on half a mesh.
"""

from __future__ import annotations

import sys
import threading
import time

import zenoh

from swarm_emulator.netmodel import session


MESH_TIMEOUT_S = 20.0


def main(listen: str, until_stdin_closes: bool = False, connect: list[str] | tuple[str, ...] = ()) -> int:
    """Route until SIGINT/SIGTERM, or (``until_stdin_closes``) until the parent that holds our
    stdin pipe goes away, however it died: a runner killed with SIGKILL leaves no router.
    ``connect``: other routers to mesh with."""
    session.check_endpoint(listen)
    for endpoint in connect:
        session.check_endpoint(endpoint)
    done = session.stop_on_signals()
    if until_stdin_closes:
        threading.Thread(target=lambda: (sys.stdin.buffer.read(), done.set()), daemon=True).start()
    try:
        z = zenoh.open(session.config("router", listen=[listen], connect=list(connect)))
    except zenoh.ZError as exc:
        print(f"router: cannot listen on {listen}: {exc}", file=sys.stderr)
        return 1
    with z:
        deadline = time.monotonic() + MESH_TIMEOUT_S
        while connect and not list(z.info.routers_zid()):
            if done.wait(0.01) or time.monotonic() > deadline:
                print(f"router: no router reached at {', '.join(connect)} within {MESH_TIMEOUT_S:g} s",
                      file=sys.stderr)
                return 1
        print(f"router listening on {listen}" + (f", meshed with {', '.join(connect)}" if connect else ""),
              flush=True)
        while not done.wait(0.5):
            pass
    return 0
