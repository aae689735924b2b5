"""``swarm router``: a zenoh router as a Python process (no ``zenohd`` binary is available here).

Multicast scouting and gossip are off and it listens on loopback unless told otherwise. It prints
one line, ``router listening on <endpoint>``, once it accepts connections (the runner waits for
that line), and closes its session on SIGINT/SIGTERM.
"""

from __future__ import annotations

import signal
import sys
import threading

import zenoh

from netmodel import session


def main(listen: str) -> int:
    session.check_endpoint(listen)
    done = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: done.set())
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
