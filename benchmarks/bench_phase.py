"""What the phase of publishing, and the way poses are taken in, cost zenoh clients: bare
clients at 10 Hz, their puts spread evenly over a period, in a few phase slots, or all at one
instant; each receiving every other client's puts by polling, by a callback, or from a relay.

    python benchmarks/bench_phase.py [--clients 50] [--slots 1,4,50] [--seconds 6]
                                     [--receive poll,direct,relay]

Each client, its own process through one ``swarm router`` on 127.0.0.1, puts a 40-byte payload
at 10 Hz in phase slot ``i % slots`` of the wall clock's grid, and takes in every client's puts:

* ``poll``: from a ring channel polled every 5 ms (a robot without a relay);
* ``thread`` / ``direct``: stamped and queued by a callback run in a Python thread of
  zenoh-python's (its default) or in zenoh's own thread (``indirect=False``); the main thread
  sleeps until its next put;
* ``relay``: as ``direct``, but from one relay process that gathers each burst of puts for
  ``netmodel.relay.FLUSH_S`` and puts it as one message (``swarm run --relay``).

Per mode and slot count it prints the mean CPU of a client (all its threads), the relay's, and
the delay from put to arrival. ``--slots`` equal to ``--clients`` is evenly spread; 1 is one
common instant. This is the measurement behind ``agent.robot.PHASE_SLOTS`` and the relay.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import subprocess
import sys
import time

import msgpack

from swarm_emulator.netmodel import session

PERIOD, POLL = 0.1, 0.005


def client(i: int, endpoint: str, start: float, seconds: float, phase: float, receive: str) -> None:
    import zenoh

    z = zenoh.open(session.config("client", connect=[endpoint]))
    inbox: list[tuple[float, bytes]] = []
    if receive == "poll":
        sub = z.declare_subscriber("phase/*", zenoh.handlers.RingChannel(4096))
    else:  # stamp and enqueue; the main thread wakes only to publish
        stamp = zenoh.handlers.Callback(lambda s: inbox.append((time.time(), s.payload.to_bytes())),
                                        indirect=receive == "thread")
        sub = z.declare_subscriber("relayed" if receive == "relay" else "phase/*", stamp)
    pub = z.declare_publisher(f"phase/{i}")
    delays: list[float] = []
    while time.time() < start:  # everybody subscribed before anyone is measured
        time.sleep(0.01)
    inbox.clear()
    cpu0, tick = time.process_time(), start + phase
    while tick < start + seconds:
        while (left := tick - time.time()) > 0:
            time.sleep(min(left, POLL) if receive == "poll" else left)
            while receive == "poll" and (s := sub.try_recv()) is not None:
                delays.append(time.time() - msgpack.unpackb(s.payload.to_bytes())["t"])
        if inbox:
            arrived, inbox[:] = inbox[:], []
            for at, b in arrived:
                t = msgpack.unpackb(b)["t"]  # one send time, or a relayed slot's list of them
                delays.extend(at - x for x in t) if receive == "relay" else delays.append(at - t)
        pub.put(msgpack.packb({"t": time.time(), "p": [0.5, 0.5]}))
        tick += PERIOD
    cpu = (time.process_time() - cpu0) / seconds
    sub.undeclare()
    z.close()
    delays.sort()
    print(json.dumps({"cpu": cpu, "mean": statistics.fmean(delays), "p99": delays[int(0.99 * (len(delays) - 1))]}))


def relay(endpoint: str, start: float, seconds: float) -> None:
    """What ``netmodel.relay`` does, bare: a burst of puts, FLUSH_S after its first, as one put."""
    import threading

    import zenoh

    from swarm_emulator.netmodel.relay import FLUSH_S

    z = zenoh.open(session.config("client", connect=[endpoint]))
    burst, inbox = threading.Event(), []

    def arrived(sample) -> None:
        inbox.append(sample.payload.to_bytes())
        burst.set()

    sub = z.declare_subscriber("phase/*", zenoh.handlers.Callback(arrived, indirect=False))
    pub = z.declare_publisher("relayed")
    cpu0 = None
    while time.time() < start + seconds:
        if cpu0 is None and time.time() >= start:
            cpu0 = time.process_time()
        if burst.wait(0.05):
            time.sleep(FLUSH_S)
            burst.clear()
            got = inbox[:]
            del inbox[:len(got)]
            pub.put(msgpack.packb({"t": [msgpack.unpackb(b)["t"] for b in got]}))
    cpu = (time.process_time() - cpu0) / seconds
    sub.undeclare()
    z.close()
    print(json.dumps({"cpu": cpu}))


def measure(endpoint: str, clients: int, slots: int, seconds: float, receive: str) -> dict:
    start = time.time() + 4 + 0.05 * clients
    relayed = None if receive != "relay" else subprocess.Popen(
        [sys.executable, __file__, "--relay", endpoint, repr(start), repr(seconds)],
        stdout=subprocess.PIPE, start_new_session=True)
    procs = [subprocess.Popen([sys.executable, __file__, "--client", str(i), endpoint, repr(start),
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
                             "relay that puts a burst as one message)")
    parser.add_argument("--relay", nargs=3, help=argparse.SUPPRESS)
    parser.add_argument("--client", nargs=6, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.relay:
        relay(args.relay[0], float(args.relay[1]), float(args.relay[2]))
        return
    if args.client:
        i, endpoint, start, seconds, phase, receive = args.client
        client(int(i), endpoint, float(start), float(seconds), float(phase), receive)
        return
    import tempfile
    from pathlib import Path

    from swarm_emulator.experiments import runner

    router = runner.start_local_router(Path(tempfile.mkdtemp(prefix="bench-phase-")))
    try:
        print("| receive | slots | client CPU % | relay CPU % | delay mean ms | delay p99 ms |\n"
              "|---|---|---|---|---|---|")
        for receive in args.receive.split(","):
            for slots in map(int, args.slots.split(",")):
                r = measure(router.endpoint, args.clients, slots, args.seconds, receive)
                print(f"| {receive} | {slots} | {100 * r['cpu']:.2f} | {100 * r['relay_cpu']:.1f} | "
                      f"{1e3 * r['mean']:.1f} | "
                      f"{1e3 * r['p99']:.1f} |", flush=True)
    finally:
        runner.stop_all([router])


if __name__ == "__main__":
    main()
