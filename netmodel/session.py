"""Zenoh session settings and the key space of a run.

Settings the middleware's measured behaviour calls for (docs/middleware.md says how each was
measured and how to re-check it): multicast scouting and gossip off
(otherwise peers find each other over the machine's real interface), shared memory off (it leaves
files in /dev/shm), loopback unless asked otherwise, and a connect timeout so that a client
started a moment before its router waits for it instead of failing at once, and retries every
0.5 s at most, so a client that lost its router is back within about that of the router's
return (zenoh's default backs off to 4 s: attempts 1, 3, 7 s after the loss, which a
run.watchdog_s of 5 s does not outlast; measured in docs/reliability.md).
"""

from __future__ import annotations

import json
import os
import signal
import socket
import sys
import threading

import zenoh

# zenoh's runtime in one worker thread: its receive, transmit and network tasks hand over to the
# application's, so a message crosses fewer threads on its way to our ring channels. Measured
# with the emulator on a 2-core machine (docs/middleware.md, the ZENOH_RUNTIME row): 50 robots,
# full topology, mean delay 13.6 against 19.7 ms, p99 34 against 119 ms, no late tick against
# 0.55 %, each robot 3.2 % of a core against 3.5 %. zenoh reads the variable when a process
# first opens a session, so it is set here, before; a ZENOH_RUNTIME the user set is left as it is.
RUNTIME = "(rx: (handover: app), acc: (handover: app), tx: (handover: app), " \
          "net: (handover: app), app: (worker_threads: 1))"


def config(mode: str, listen: list[str] | tuple[str, ...] = (), connect: list[str] | tuple[str, ...] = (),
           connect_timeout_s: float = 15.0, auth=None, passwords_file=None,
           access_control: dict | None = None, tls=None, burst_queue: bool = False) -> zenoh.Config:
    """A zenoh config for ``mode`` ("router", "client" or "peer") on the given endpoints; a
    client waits up to ``connect_timeout_s`` for its router.

    Security (``netmodel.security``): a client logs in with ``auth`` (its ``.user`` and
    ``.password``); a router admits the users of ``passwords_file`` (``user:password`` lines)
    and enforces ``access_control``, the section of that name in zenoh's config. ``tls`` (its
    ``.ca``, ``.cert`` and ``.key`` paths, ``security.TlsFiles``): on ``tls/`` links show that
    certificate on both ends and accept only a peer whose certificate the CA signed (mutual TLS).
    ``burst_queue``: a transmit queue of BURST_QUEUE batches at ``DELIVERY_QOS``'s priority
    instead of zenoh's 2, for a relay that puts a slot's deliveries at once."""
    os.environ.setdefault("ZENOH_RUNTIME", RUNTIME)
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    # With scouting off there is nothing to wait for; zenoh's default delay of 500 ms made every
    # router's open take half a second, on every run's critical path (docs/middleware.md)
    conf.insert_json5("scouting/delay", "0")
    conf.insert_json5("transport/shared_memory/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if mode != "router":
        conf.insert_json5("connect/timeout_ms", str(int(connect_timeout_s * 1000)))
        conf.insert_json5("connect/retry", json.dumps(
            {"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 2}))
    if burst_queue:
        conf.insert_json5("transport/link/tx/queue/size/data_high", str(BURST_QUEUE))
    if auth is not None:
        conf.insert_json5("transport/auth/usrpwd/user", json.dumps(auth.user))
        conf.insert_json5("transport/auth/usrpwd/password", json.dumps(auth.password))
    if passwords_file is not None:
        conf.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(passwords_file)))
    if access_control is not None:
        conf.insert_json5("access_control", json.dumps(access_control))
    if tls is not None:
        for key, path in (("root_ca_certificate", tls.ca), ("listen_certificate", tls.cert),
                          ("listen_private_key", tls.key), ("connect_certificate", tls.cert),
                          ("connect_private_key", tls.key)):
            conf.insert_json5(f"transport/link/tls/{key}", json.dumps(str(path)))
        conf.insert_json5("transport/link/tls/enable_mtls", "true")
    return conf


# The exit status of a robot or relay that gave up on a silent supervisor (its watchdog); the
# runner tells such an exit from a crash by it.
EXIT_WATCHDOG = 3

# The supervisor's commands (its heartbeat among them) go ahead of the poses and reports that
# share a robot's link: zenoh keeps one queue per priority on every link, and express skips the
# wait for a batch. A robot whose link is backed up with poses then still hears its supervisor
# and does not give up on its watchdog.
COMMAND_QOS = {"priority": zenoh.Priority.INTERACTIVE_HIGH, "express": True}
# What a relay delivers to a robot must reach it before its tick (netmodel.relay): ahead of the
# poses on the robot's link, below the commands. Not express: a relay puts a slot's messages in
# a burst, and express ones (each its own batch) overflowed the link's queue, which drops under
# zenoh's default congestion control: up to 40 % of some robots' messages lost with 30 robots,
# none without express (docs/middleware.md). BLOCK instead of drop stalled the whole run. A
# slot's deliveries on the full topology (25 robots x 99 poses, ~110 kB) still overflowed
# zenoh's 2 batches of 64 kB at this priority (1.4 % lost at 100 robots): a relay's session
# queues BURST_QUEUE of them.
DELIVERY_QOS = {"priority": zenoh.Priority.DATA_HIGH}
BURST_QUEUE = 16


def stop_on_signals() -> threading.Event:
    """An event set by SIGINT or SIGTERM: every process of a run polls one in its loop."""
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    return stop


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port free on ``host`` right now (each run picks its own, so runs can coexist)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def check_endpoint(endpoint: str) -> str:
    """Reject an endpoint zenoh would misread, with a message that names it."""
    proto, sep, rest = endpoint.partition("/")
    host, colon, port = rest.rpartition(":")
    if not sep or proto not in ("tcp", "udp", "quic", "tls", "ws") or not colon or not host \
            or not (port.isascii() and port.isdigit()) or not 0 < int(port) < 65536:
        raise ValueError(f"endpoint {endpoint!r}: expected PROTO/HOST:PORT, e.g. tcp/127.0.0.1:7447")
    return endpoint


class Keys:
    """The key expressions of one run; the run id keeps two runs on one router apart."""

    def __init__(self, run: str):
        if not run or any(c in run for c in "/*$?#"):
            raise ValueError(f"run id {run!r}: must be non-empty without '/', '*', '$', '?', '#'")
        base = f"swarm/{run}"
        self.pose_all = f"{base}/pose/*/*"  # every cell (netmodel.spatial), every robot
        self.truth_all = f"{base}/truth/*"
        self.cmd_all = f"{base}/cmd/all"
        self.robot_alive_all = f"{base}/alive/robot/*"
        self.relayed_all = f"{base}/relayed/*"  # what the relays deliver to every robot
        self.relay_report_all = f"{base}/relay/*"
        self.supervisor_alive = f"{base}/alive/supervisor"
        self.everything = f"{base}/**"
        self._base = base

    def pose(self, i: int, cell: tuple[int, int] = (0, 0)) -> str:
        """Robot ``i``'s pose key while it is in ``cell`` of the run's netmodel.spatial grid."""
        return f"{self._base}/pose/{cell[0]}_{cell[1]}/{i}"

    def pose_cell(self, cell: tuple[int, int]) -> str:
        """Every robot's pose while in ``cell``."""
        return f"{self._base}/pose/{cell[0]}_{cell[1]}/*"

    def truth(self, i: int) -> str:
        return f"{self._base}/truth/{i}"

    def cmd(self, i: int) -> str:
        return f"{self._base}/cmd/{i}"

    def robot_alive(self, i: int) -> str:
        return f"{self._base}/alive/robot/{i}"

    def relayed(self, i: int) -> str:
        """What a relay delivers to robot ``i`` (netmodel.relay)."""
        return f"{self._base}/relayed/{i}"

    def relay_report(self, k: int) -> str:
        return f"{self._base}/relay/{k}"

    def relay_alive(self, k: int) -> str:
        return f"{self._base}/alive/relay/{k}"


def key_id(key: str) -> int | None:
    """The robot id at the end of a key (``.../pose/3`` -> 3), None if it is not one."""
    tail = str(key).rpartition("/")[2]
    # isascii: "²" is a digit to isdigit() and not to int()
    return int(tail) if tail.isascii() and tail.isdigit() and len(tail) < 7 else None


def open_client(connect: list[str], timeout_s: float, who: str, auth=None,
                burst_queue: bool = False) -> zenoh.Session | None:
    """A client session, or None after printing one line that names ``who`` and the endpoints.
    ``auth`` (``security.Credentials``) logs in to a secured router; a secured router refuses a
    client without or with wrong credentials by letting its connect time out. ``burst_queue``:
    as :func:`config`'s."""
    try:
        return zenoh.open(config("client", connect=connect, connect_timeout_s=timeout_s, auth=auth,
                                 burst_queue=burst_queue))
    except zenoh.ZError as exc:
        hint = "" if auth is None else f" as user {auth.user} (are the credentials right?)"
        print(f"{who}: cannot reach a router at {', '.join(connect)} within {timeout_s:g} s{hint} ({exc})",
              file=sys.stderr)
        return None
