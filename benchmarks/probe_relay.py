"""What a relayed run's deliveries look like on the wire: on time, held over, lost.

    python benchmarks/probe_relay.py [--seconds 6] [--after 5] -- [swarm run options ...]
    python benchmarks/probe_relay.py -- --set swarm.n_robots=100 --set network.range=0.3 \
        --set 'control.law="voronoi"' --set 'environment.density="uniform"' --set control.gain=4 \
        --set run.duration_s=20 --set run.tolerance=1e-12

Starts ``swarm run`` with the given options (the relay transport: 30 robots or more, or
``--relay``), waits ``--after`` seconds, then listens for ``--seconds`` to everything the
relays put to the robots (``swarm/<run>/relayed/*``, as a client of the run's router) and
prints, from the messages themselves (``wire.Deliveries``):

* messages, and the share that arrived after the tick they were put for (``tick``): a robot
  counts each pose of such a message from its availability plus the time from that tick until
  it took the message in (``Receiver.take_decided``);
* the median and 5th percentile of tick minus arrival (how much margin the messages had);
* the poses held over (availability clamped to just after the previous tick: they reached
  the relay after the last message for the tick they could have made) and the availability
  lag of the others (availability minus send time);
* per robot, the messages seen against the relay's own count of poses delivered to it (the
  6th count each message carries): a robot whose key saw fewer poses than the relay delivered
  lost messages on the way (the robots' ``undelivered`` count says the same from their side).

This listener is one more zenoh client on the machine, so the run it watches is a little
busier than it would be alone. The figures behind the relay's transmit queue (docs/middleware.md)
were taken this way, and those for which it once put two messages a tick ("Why two messages a
tick rather than one" in ``git show 4e5ca9f:docs/benchmarks.md``; a robot now waits at its tick
for the one message, ``agent.robot.DELIVERY_WAIT_SLOTS``).
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import numpy as np
import zenoh

from swarm_emulator.netmodel import session, wire


def _run_of(run_dir: Path, timeout: float = 60.0) -> tuple[str, str]:
    """The run id and router endpoint of the run writing ``run_dir`` (its supervisor's arguments)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            pid = json.loads((run_dir / "pids.json").read_text())["supervisor"]
            args = Path(f"/proc/{pid}/cmdline").read_text().split("\0")
            return args[args.index("--run") + 1], args[args.index("--connect") + 1]
        except (OSError, KeyError, ValueError):
            time.sleep(0.1)  # the runner has not started the supervisor yet
    raise SystemExit(f"no supervisor in {run_dir} within {timeout:g} s")


def listen(run: str, endpoint: str, seconds: float, period: float) -> None:
    got: dict[str, list[tuple[float, bytes]]] = collections.defaultdict(list)

    def arrived(sample: zenoh.Sample) -> None:
        got[str(sample.key_expr)].append((time.time(), sample.payload.to_bytes()))

    with zenoh.open(session.config("client", connect=[endpoint])) as z:
        sub = z.declare_subscriber(session.Keys(run).relayed_all,
                                   zenoh.handlers.Callback(arrived, indirect=False))
        time.sleep(seconds)
        sub.undeclare()
    late, margin, held, lag, short = 0, [], 0, [], []
    for messages in got.values():
        parsed = [(at, wire.parse_deliveries(b, 10**6)[0]) for at, b in messages]
        for at, m in parsed:
            late += at > m.tick
            margin.append(m.tick - at)
            over = m.available == np.nextafter(m.tick - period, np.inf)
            held += int(over.sum())
            lag.extend((m.available[~over] - m.poses.t[~over]).tolist())
        seen = sum(len(m.poses.ids) for _, m in parsed)
        delivered = parsed[-1][1].counts[5] - parsed[0][1].counts[5] + len(parsed[0][1].poses.ids)
        short.append(seen / delivered if delivered else 1.0)
    n = sum(len(v) for v in got.values())
    if not n:
        raise SystemExit("no deliveries heard: is the run relayed (30 robots or more, or --relay)?")
    print(f"messages {n} to {len(got)} robots; after their tick {late / n:.1%}; tick - arrival "
          f"median {1e3 * np.median(margin):.1f} ms, 5th percentile {1e3 * np.percentile(margin, 5):.1f} ms")
    print(f"poses held over {held} of {held + len(lag)}; availability lag of the others mean "
          f"{1e3 * np.mean(lag):.1f} ms, p99 {1e3 * np.percentile(lag, 99):.1f} ms")
    print(f"poses seen / delivered by the relay, per robot: lowest {min(short):.1%}, "
          f"{sum(s < 0.999 for s in short)} robots below 99.9 %")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=6.0)
    parser.add_argument("--after", type=float, default=5.0, help="seconds after the run's start")
    parser.add_argument("run_args", nargs=argparse.REMAINDER, help="-- then swarm run's options")
    args = parser.parse_args()
    extra = args.run_args[1:] if args.run_args[:1] == ["--"] else args.run_args
    out = Path(tempfile.mkdtemp(prefix="probe-relay-")) / "run"
    proc = subprocess.Popen([sys.executable, "-m", "swarm_emulator.experiments.cli", "run",
                             "--out", str(out), *extra], start_new_session=True)
    try:
        run, endpoint = _run_of(out)
        rate = tomllib.loads((out / "config.toml").read_text())["control"]["rate_hz"]
        time.sleep(args.after)  # into the run proper, past its start-up
        listen(run, endpoint, args.seconds, 1.0 / rate)
        proc.wait(timeout=600)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)  # the run's own group: the runner ends its children
            proc.wait(timeout=60)


if __name__ == "__main__":
    main()
