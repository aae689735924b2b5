"""``swarm router``: a zenoh router as a Python process (no ``zenohd`` binary is available here).

Multicast scouting and gossip are off and it listens on loopback unless told otherwise. It prints
one line, ``router listening on <endpoint>``, once it accepts connections (the runner waits for
that line), and closes its session on SIGINT/SIGTERM.
"""

from __future__ import annotations

import sys
import threading

import zenoh

from swarm_emulator.netmodel import session


def main(listen: str, until_stdin_closes: bool = False) -> int:
    """Route until SIGINT/SIGTERM, or (``until_stdin_closes``) until the parent that holds our
    stdin pipe goes away, however it died: a runner killed with SIGKILL leaves no router."""
    session.check_endpoint(listen)
    done = session.stop_on_signals()
    if until_stdin_closes:
        threading.Thread(target=lambda: (sys.stdin.buffer.read(), done.set()), daemon=True).start()
    try:
        z = zenoh.open(session.config("router", listen=[listen]))
    except zenoh.ZError as exc:
        print(f"router: cannot listen on {listen}: {exc}", file=sys.stderr)
        return 1
    with z:
        print(f"router listening on {listen}", flush=True)
        while not done.wait(0.5):
            pass
    return 0
