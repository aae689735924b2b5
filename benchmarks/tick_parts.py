"""The parts of a relayed robot's tick, each timed alone in this process, hot and cold.

    python benchmarks/tick_parts.py [--neighbours 10] [--calls 300] [--instructions | --bytecodes]

A robot of a 100-robot swarm (Voronoi, uniform density, range 0.2, relayed) is built as its
process builds it (``agent.logic.RobotLogic``), started, and given ``--neighbours`` neighbours.
Then, as CPU time of this thread (``time.thread_time``):

* receive: parse one of the relay's messages of that many poses and take it in, as
  ``Robot._receive_relayed`` does once a tick with the usual one (``wire.parse_few_deliveries``,
  ``RobotLogic.take_few_decided``); and the numpy way, as any other goes
  (``wire.parse_deliveries``, ``RobotLogic.take_decided``);
* law: one control tick (``RobotLogic.tick``: the Voronoi cell and its integrals), each from the
  same position; and three of its pieces alone: the view of what the robot knows
  (``RobotLogic._view``), the cell (``voronoi.cell_vertices``) and the control from the cell's
  moments (``control._finish``);
* encode: the pose and the truth report a tick puts (``wire.encode_pose``, ``encode_truth``);
* report (once a second): the counters a truth report carries once a second, those that
  changed in the last second (``Robot._publish``), of a robot that has measured 10 s of delays
  spread over 0-20 ms (a counter per 0.1 ms bin filled: ``netmodel.link.delay_bin``);
* relay, a slot: the relay of that swarm (``netmodel.relay.Relay``, its zenoh publishers
  stubbed) takes in the poses of one phase slot's 25 robots and puts each of those robots its
  message (``Relay.take_in``, ``Relay.put_due``): a quarter of its work a tick;
* put: a zenoh put of a pose-sized payload through a router of this process's, in a burst (one
  after another) and alone (2 ms apart, as a robot's are).

Hot is the median of a call right after the same call; cold is a call right after reading 32 MB,
as a robot's first call after its sleep finds its caches emptied by a hundred other processes.
The machine's speed varies 2-3x between sessions: compare rows through the stated reference
printed above them (``timing.reference_us``).

``--instructions`` counts instead the machine instructions of one call of each part (receive,
law, encode, the relay's slot), under ``valgrind --tool=cachegrind``: the count of 3000 calls less that of 1000,
over 2000, with ``PYTHONHASHSEED=0``. It does not follow the machine's speed or load: two runs
on one machine differed by up to 5 % (encode: 20 %), against 2-3x for times, so a change of the
code shows on any machine. About a minute.

``--bytecodes`` counts the Python bytecodes one call of each part executes (``sys.settrace``'s
opcode events; exact and the same on every machine) and names the three functions that execute
most of them. Python's own work is most of a robot's CPU in a run (docs/benchmarks.md profiles
a 200-robot run's robots with perf), so these counts say which part a change of the code makes
cheaper; a numpy call is one bytecode here however much it costs, so the way with fewer
bytecodes is not always the faster (receive, the numpy way).

Figures of docs/benchmarks.md's note under the Scale table.
"""

from __future__ import annotations

import argparse
import collections
import os
import re
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

import timing

SETS = ['control.law="voronoi"', 'environment.density="uniform"', "network.range=0.2",
        "swarm.n_robots=100", 'network.transport="relay"']


def timed(f, calls: int, evict: np.ndarray | None = None) -> float:
    """Median CPU seconds of ``f()``: right after a first call (hot), or after reading ``evict``."""
    out = []
    for _ in range(calls):
        if evict is None:
            f()
        else:
            evict.sum()
        t = time.thread_time()
        f()
        out.append(time.thread_time() - t)
    return statistics.median(out)


def robot(k: int):
    """A started robot 1 of the swarm with ``k`` neighbours near it, and one relay message of them."""
    from swarm_emulator.agent.logic import RobotLogic
    from swarm_emulator.experiments import config as C
    from swarm_emulator.netmodel import wire

    now = time.time()
    logic = RobotLogic(C.load(None, SETS), 1, now)
    logic.obey({"cmd": "start", "t": now}, now)
    logic.pos = np.array([0.5, 0.5])
    rng = np.random.default_rng(0)
    payload = wire.encode_deliveries(now, np.arange(2, 2 + k), np.arange(k) + 20, np.full(k, now - 0.01),
                                     0.5 + (rng.random((k, 2)) - 0.5) * 0.3, np.full(k, now), (1, 2, 3, 4, 5, 6))
    logic.take_decided(wire.parse_deliveries(payload, 100)[0], now, now)
    return logic, payload, now


def puts(calls: int) -> tuple[float, float]:
    """Median CPU of a put in a burst and alone (2 ms apart), through a router of this process's."""
    import zenoh

    from swarm_emulator.netmodel import session

    ep = f"tcp/127.0.0.1:{session.free_port()}"
    with zenoh.open(session.config("router", listen=[ep])), \
            zenoh.open(session.config("client", connect=[ep])) as a, \
            zenoh.open(session.config("client", connect=[ep])) as b:
        sub = b.declare_subscriber("bench/**", zenoh.handlers.RingChannel(64))
        pub = a.declare_publisher("bench/1")
        payload = bytes(60)
        burst = timed(lambda: pub.put(payload), calls)
        alone = []
        for _ in range(calls):
            time.sleep(0.002)
            t = time.thread_time()
            pub.put(payload)
            alone.append(time.thread_time() - t)
        pub.undeclare()
        sub.undeclare()
    return burst, statistics.median(alone)


def parts(k: int) -> dict:
    """The parts of a tick of a robot with ``k`` neighbours, by name."""
    from swarm_emulator.netmodel import wire

    logic, payload, now = robot(k)

    def receive():
        few = wire.parse_few_deliveries(payload, 100)
        logic._nb_seq[:] = -1  # so that its poses are news again
        if not logic.take_few_decided(few, now, now):
            raise AssertionError("the usual message was not taken in scalars")

    def receive_numpy():  # any message but the usual one (Robot._receive_relayed)
        got, _ = wire.parse_deliveries(payload, 100)
        logic._nb_seq[:] = -1
        logic.take_decided(got, now, now)

    def encode():
        pose = logic.pose(now)
        wire.encode_pose(pose.id, pose.seq, pose.t, pose.p, pose.message, pose.heading)
        wire.encode_truth(1, 5, now, logic.pos, logic.u, logic.mode, 123, logic.used(), {}, logic.residual,
                          logic.report, logic.heading)

    # a report's counters, as a robot puts them once a second (Robot._publish): after 10 s of
    # ticks whose delays spread over 0-20 ms, those that changed in the last second
    reporter, _, _ = robot(k)
    delays = np.random.default_rng(2).uniform(0.0, 0.02, (110, k))
    for tick, d in enumerate(delays.tolist()):
        if tick == 100:
            before = reporter.counters()
        reporter.receiver._count_few_delays(d)

    def report():
        counters = reporter.counters()
        changed = {k: v for k, v in counters.items() if before.get(k) != v}
        wire.encode_truth(1, 5, now, reporter.pos, reporter.u, reporter.mode, 123, [], changed,
                          reporter.residual, reporter.report, reporter.heading, False)

    start = logic.pos

    def law():
        logic.pos = start  # the tick moves the robot: each call from the same position
        logic.tick(now, 0.1)

    # three pieces of the law's tick, each alone: what the robot knows (laws.View), its cell,
    # and the control from the cell's moments
    from swarm_emulator.agent import control, voronoi
    known = logic._known()
    view = logic._view(now, 0.1, known)
    mass, fx, fy = voronoi.cell_mass_first(voronoi.cell_vertices(view.position, view.neighbour_positions),
                                           logic.grid.density)
    law_of = control.law_from_config(logic.cfg.control)
    return {"receive": receive, "receive, the numpy way": receive_numpy, "law": law, "law: its view": lambda: logic._view(now, 0.1, known),
            "law: the cell": lambda: voronoi.cell_vertices(view.position, view.neighbour_positions),
            "law: the control from the cell": lambda: control._finish(law_of, view.position, mass, (fx, fy)),
            "encode": encode, "report (once a second)": report, "relay, a slot": relay_slot()}


def relay_slot():
    """One phase slot's work of the relay of a 100-robot swarm (range 0.2, 4 slots, ideal link):
    take in the poses of the slot's 25 robots and put each of them its message."""
    import threading

    from swarm_emulator.experiments import config as C
    from swarm_emulator.netmodel import session, wire
    from swarm_emulator.netmodel.relay import Decider, Relay

    class Publisher:  # zenoh's put is timed apart ("put" below)
        def __init__(self, key, **qos):
            pass

        def put(self, payload):
            pass

    class Session:
        declare_publisher = Publisher

    n, now = 100, time.time()
    cfg = C.load(None, SETS)
    keys = session.Keys("bench")
    relay = Relay(Decider(range(n), n, 0, cfg.network, slots=4), keys, Session(), 0, 0.1, threading.Event())
    xy = np.random.default_rng(1).random((n, 2)).tolist()
    relay.decider.hear(np.arange(n), np.zeros(n, np.int64), np.full(n, now), np.array(xy), np.full(n, now))
    relay.put_due(0, now + 1.0)
    # the same poses each call: the relay's models take them as they come (not its robots)
    inbox = [(now, wire.encode_pose(i, 1, now, xy[i]), keys.pose(i)) for i in range(0, n, 4)]

    def work():
        relay.inbox.extend(inbox)
        relay.take_in()
        relay.put_due(0, now + 1.0)

    return work


def instructions(part: str, k: int, calls: int) -> int:
    """The instructions valgrind counts in a process that runs ``part`` ``calls`` times."""
    argv = ["valgrind", "--tool=cachegrind", "--cache-sim=no", "--cachegrind-out-file=/dev/null",
            sys.executable, __file__, "--part", part, "--neighbours", str(k), "--calls", str(calls)]
    err = subprocess.run(argv, capture_output=True, text=True, check=True,
                         env=os.environ | {"PYTHONHASHSEED": "0"}).stderr
    return int(re.search(r"I\s+refs:\s+([\d,]+)", err).group(1).replace(",", ""))


def bytecodes(f) -> collections.Counter:
    """The bytecodes one call of ``f`` executes (``sys.settrace``'s opcode events), by function."""
    counts: collections.Counter = collections.Counter()

    def trace(frame, event, arg):
        frame.f_trace_opcodes = True
        if event == "opcode":
            code = frame.f_code
            counts[f"{code.co_name} ({Path(code.co_filename).name}:{code.co_firstlineno})"] += 1
        return trace

    sys.settrace(trace)
    try:
        f()
    finally:
        sys.settrace(None)
    return counts


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--neighbours", type=int, default=10, help="poses in the relay's message")
    parser.add_argument("--calls", type=int, default=300, help="timed calls of each part")
    parser.add_argument("--instructions", action="store_true",
                        help="count each part's instructions per call under valgrind instead of timing it")
    parser.add_argument("--bytecodes", action="store_true",
                        help="count the Python bytecodes of a call of each part (and where they are) instead")
    parser.add_argument("--part", help=argparse.SUPPRESS)  # under valgrind: run one part --calls times
    args = parser.parse_args()
    if args.part:
        f = parts(args.neighbours)[args.part]
        for _ in range(args.calls):
            f()
        return
    if args.instructions:
        print(f"| part | instructions a call |\n|---|---|")
        for name in ("receive", "law", "encode", "relay, a slot"):
            per_call = (instructions(name, args.neighbours, 3000) - instructions(name, args.neighbours, 1000)) / 2000
            print(f"| {name} | {per_call:,.0f} |", flush=True)
        return
    if args.bytecodes:
        print("| part | bytecodes a call | most of them in |\n|---|---|---|")
        for name, f in parts(args.neighbours).items():
            for _ in range(10):  # past first calls' one-off work
                f()
            got = bytecodes(f)
            where = ", ".join(f"{fn} {c:,}" for fn, c in got.most_common(3))
            print(f"| {name} | {sum(got.values()):,} | {where} |", flush=True)
        return
    evict = np.ones(4_000_000)  # 32 MB
    with timing.report(reference=True):
        print(f"| part | hot (us) | cold (us) |\n|---|---|---|")
        for name, f in parts(args.neighbours).items():
            print(f"| {name} | {1e6 * timed(f, args.calls):.0f} | {1e6 * timed(f, args.calls, evict):.0f} |")
        burst, alone = puts(args.calls)
        print(f"| put, in a burst / alone | {1e6 * burst:.1f} | {1e6 * alone:.1f} (alone) |")


if __name__ == "__main__":
    main()
