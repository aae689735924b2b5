"""What the phase of publishing, and the way poses are taken in, cost zenoh clients: bare
clients at 10 Hz, their puts spread evenly over a period, in a few phase slots, or all at one
instant; each receiving every other client's puts by polling, by a callback, or from a relay.

    python benchmarks/probe_phase.py [--clients 50] [--slots 1,4,50] [--seconds 6]
                                     [--receive poll,direct,relay]
    python benchmarks/probe_phase.py --wakeups

Each client, its own process through one ``swarm router`` on 127.0.0.1, puts a pose
(``wire.encode_pose``, on its key of a run's key space) at 10 Hz in phase slot ``i % slots`` of
the wall clock's grid, and takes in and decodes every client's poses as a robot does:

* ``poll``: from a ring channel polled every 5 ms (a robot without a relay);
* ``thread`` / ``direct``: stamped and queued by a callback run in a Python thread of
  zenoh-python's (its default) or in zenoh's own thread (``indirect=False``); the main thread
  sleeps until its next put;
* ``relay``: as ``direct``, but from the run's relay (``netmodel.relay.Relay`` in a process of
  its own, as ``swarm run --relay`` starts it, on an ideal full network), which puts each
  client its deliveries once a tick, decoded with ``wire.parse_deliveries``; delays measured
  as a relayed robot measures them (``Receiver.take_decided``).

Per mode and slot count it prints the mean CPU of a client (all its threads), the relay's, and
the delay from put to arrival. ``--slots`` equal to ``--clients`` is evenly spread; 1 is one
common instant. This is the measurement behind ``agent.robot.PHASE_SLOTS`` and the relay; its
figures are in docs/middleware.md.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import subprocess
import sys
import time

import numpy as np

import timing
from swarm_emulator.netmodel import session, wire

PERIOD, POLL = 0.1, 0.005
KEYS = session.Keys("phase")  # a run's key space, so the relay and the parsers are the run's


def client(i: int, n: int, endpoint: str, start: float, seconds: float, phase: float,
           receive: str) -> None:
    import zenoh

    z = zenoh.open(session.config("client", connect=[endpoint]))
    inbox: list[tuple[float, bytes]] = []
    if receive == "poll":
        sub = z.declare_subscriber(KEYS.pose_all, zenoh.handlers.RingChannel(4096))
    else:  # stamp and enqueue; the main thread wakes only to publish
        stamp = zenoh.handlers.Callback(lambda s: inbox.append((time.time(), s.payload.to_bytes())),
                                        indirect=receive == "thread")
        sub = z.declare_subscriber(KEYS.relayed(i) if receive == "relay" else KEYS.pose_all, stamp)
    pub = z.declare_publisher(KEYS.pose(i))
    delays: list[float] = []
    while time.time() < start:  # everybody subscribed before anyone is measured
        time.sleep(0.01)
    inbox.clear()
    cpu0, tick, seq = time.process_time(), start + phase, 0
    while tick < start + seconds:
        while (left := tick - time.time()) > 0:
            time.sleep(min(left, POLL) if receive == "poll" else left)
            while receive == "poll" and (s := sub.try_recv()) is not None:
                delays.append(time.time() - wire.parse_pose(s.payload.to_bytes(), n).t)
        if inbox:
            arrived, inbox[:] = inbox[:], []
            if receive == "relay":  # a robot's decode of its relay's deliveries
                for at, b in arrived:
                    msg = wire.parse_deliveries(b, n)[0]
                    seen = msg.available if at <= msg.tick else np.maximum(msg.available, at)
                    delays.extend((seen - msg.poses.t).tolist())
            else:
                delays.extend(at - wire.parse_pose(b, n).t for at, b in arrived)
        seq += 1
        pub.put(wire.encode_pose(i, seq, time.time(), (0.5, 0.5)))
        tick += PERIOD
    cpu = (time.process_time() - cpu0) / seconds
    sub.undeclare()
    z.close()
    delays.sort()
    print(json.dumps({"cpu": cpu, "mean": statistics.fmean(delays), "p99": delays[int(0.99 * (len(delays) - 1))]}))


def relay(n: int, slots: int, endpoint: str, start: float, seconds: float) -> None:
    """The run's relay itself (``netmodel.relay.Relay``), its CPU measured over the window."""
    import threading

    import zenoh

    from swarm_emulator.netmodel.relay import Decider, Relay
    from swarm_emulator.netmodel.settings import NetworkConfig

    stop, cpu = threading.Event(), []

    def window() -> None:  # no supervisor here: the window ends the relay, not its watchdog
        time.sleep(max(0.0, start - time.time()))
        cpu.append(time.process_time())
        time.sleep(seconds)
        cpu.append(time.process_time())
        stop.set()

    threading.Thread(target=window, daemon=True).start()
    with zenoh.open(session.config("client", connect=[endpoint])) as z:
        Relay(Decider(range(n), n, 0, NetworkConfig(), slots), KEYS, z, 0, PERIOD,
              stop).loop(math.inf, math.inf)
    print(json.dumps({"cpu": (cpu[1] - cpu[0]) / seconds}))


def wakeups(n: int = 200, period: float = 0.01) -> None:
    """The CPU a thread spends per timed wake-up, by ``time.sleep`` and ``threading.Event.wait``
    (a relayed robot sleeps from tick to tick; a polling one woke every 5 ms)."""
    import threading

    event = threading.Event()
    for name, wait in (("time.sleep", time.sleep), ("threading.Event.wait", event.wait)):
        cpu = time.thread_time()
        for _ in range(n):
            wait(period)
        print(f"{name}({period:g}): {1e6 * (time.thread_time() - cpu) / n:.1f} us of CPU per wake-up")


def measure(endpoint: str, clients: int, slots: int, seconds: float, receive: str) -> dict:
    start = time.time() + 4 + 0.05 * clients
    relayed = None if receive != "relay" else subprocess.Popen(
        [sys.executable, __file__, "--relay", str(clients), str(slots), endpoint, repr(start), repr(seconds)],
        stdout=subprocess.PIPE, start_new_session=True)
    procs = [subprocess.Popen([sys.executable, __file__, "--client", str(i), str(clients), endpoint, repr(start),
                               repr(seconds), repr((i % slots) * PERIOD / slots), receive],
                              stdout=subprocess.PIPE, start_new_session=True) for i in range(clients)]
    results = [json.loads(p.communicate(timeout=seconds + 120)[0]) for p in procs]
    relay_cpu = math.nan if relayed is None else json.loads(relayed.communicate(timeout=60)[0])["cpu"]
    return {"cpu": statistics.fmean(r["cpu"] for r in results), "relay_cpu": relay_cpu,
            "mean": statistics.fmean(r["mean"] for r in results),
            "p99": max(r["p99"] for r in results)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clients", type=int, default=50)
    parser.add_argument("--slots", default="1,4,50", help="slot counts, comma-separated")
    parser.add_argument("--seconds", type=float, default=6.0, help="measured seconds per slot count")
    parser.add_argument("--receive", default="poll,direct,relay",
                        help="how clients take poses in, comma-separated: poll (a ring channel "
                             "every 5 ms), thread (a callback in a thread of zenoh-python's), "
                             "direct (a callback in zenoh's own thread), relay (direct, from a "
                             "relay that puts each client its deliveries once a tick)")
    parser.add_argument("--wakeups", action="store_true",
                        help="only print the CPU a timed wake-up costs a thread, and exit")
    parser.add_argument("--relay", nargs=5, help=argparse.SUPPRESS)
    parser.add_argument("--client", nargs=7, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.wakeups:
        with timing.report():
            wakeups()
        return
    if args.relay:
        n, slots, endpoint, start, seconds = args.relay
        relay(int(n), int(slots), endpoint, float(start), float(seconds))
        return
    if args.client:
        i, n, endpoint, start, seconds, phase, receive = args.client
        client(int(i), int(n), endpoint, float(start), float(seconds), float(phase), receive)
        return
    import tempfile
    from pathlib import Path

    from swarm_emulator.experiments.run import children, runner

    with timing.report():
        router = runner.start_local_router(Path(tempfile.mkdtemp(prefix="bench-phase-")))
        try:
            print("| receive | slots | client CPU % | relay CPU % | delay mean ms | delay p99 ms |\n"
                  "|---|---|---|---|---|---|")
            for receive in args.receive.split(","):
                for slots in map(int, args.slots.split(",")):
                    r = measure(router.endpoint, args.clients, slots, args.seconds, receive)
                    print(f"| {receive} | {slots} | {100 * r['cpu']:.2f} | {100 * r['relay_cpu']:.1f} | "
                          f"{1e3 * r['mean']:.1f} | {1e3 * r['p99']:.1f} |", flush=True)
        finally:
            children.stop_all([router])


if __name__ == "__main__":
    main()
