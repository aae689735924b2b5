"""What the phase of publishing costs zenoh clients: bare clients at 10 Hz, their puts spread
evenly over a period, in a few phase slots, or all at one instant.

    python benchmarks/bench_phase.py [--clients 50] [--slots 1,4,50] [--seconds 6]

Each client, its own process through one ``swarm router`` on 127.0.0.1, puts a 40-byte payload
at 10 Hz in phase slot ``i % slots`` of the wall clock's grid and polls a ring channel of every
client's puts every 5 ms, as a robot does. Per slot count it prints the mean CPU of a client (all
its threads) and the delay from put to poll. ``--slots`` equal to ``--clients`` is evenly spread;
1 is one common instant. This is the measurement behind ``agent.robot.PHASE_SLOTS``.
"""

from __future__ import annotations

import argparse
import json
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
        sub = z.declare_subscriber("phase/*", stamp)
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
            delays.extend(at - msgpack.unpackb(b)["t"] for at, b in arrived)
        pub.put(msgpack.packb({"t": time.time(), "p": [0.5, 0.5]}))
        tick += PERIOD
    cpu = (time.process_time() - cpu0) / seconds
    sub.undeclare()
    z.close()
    delays.sort()
    print(json.dumps({"cpu": cpu, "mean": statistics.fmean(delays), "p99": delays[int(0.99 * (len(delays) - 1))]}))


def measure(endpoint: str, clients: int, slots: int, seconds: float, receive: str) -> dict:
    start = time.time() + 4 + 0.05 * clients
    procs = [subprocess.Popen([sys.executable, __file__, "--client", str(i), endpoint, repr(start),
                               repr(seconds), repr((i % slots) * PERIOD / slots), receive],
                              stdout=subprocess.PIPE, start_new_session=True) for i in range(clients)]
    results = [json.loads(p.communicate(timeout=seconds + 120)[0]) for p in procs]
    return {"cpu": statistics.fmean(r["cpu"] for r in results),
            "mean": statistics.fmean(r["mean"] for r in results),
            "p99": max(r["p99"] for r in results)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clients", type=int, default=50)
    parser.add_argument("--slots", default="1,4,50", help="slot counts, comma-separated")
    parser.add_argument("--seconds", type=float, default=6.0, help="measured seconds per slot count")
    parser.add_argument("--receive", default="poll,callback",
                        help="how clients take poses in, comma-separated: poll (a ring channel "
                             "every 5 ms) or callback (stamped in zenoh's thread, taken at the tick)")
    parser.add_argument("--client", nargs=6, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.client:
        i, endpoint, start, seconds, phase, receive = args.client
        client(int(i), endpoint, float(start), float(seconds), float(phase), receive)
        return
    import tempfile
    from pathlib import Path

    from swarm_emulator.experiments import runner

    router = runner.start_local_router(Path(tempfile.mkdtemp(prefix="bench-phase-")))
    try:
        print("| receive | slots | client CPU % | delay mean ms | delay p99 ms |\n|---|---|---|---|---|")
        for receive in args.receive.split(","):
            for slots in map(int, args.slots.split(",")):
                r = measure(router.endpoint, args.clients, slots, args.seconds, receive)
                print(f"| {receive} | {slots} | {100 * r['cpu']:.2f} | {1e3 * r['mean']:.1f} | "
                      f"{1e3 * r['p99']:.1f} |", flush=True)
    finally:
        runner.stop_all([router])


if __name__ == "__main__":
    main()
