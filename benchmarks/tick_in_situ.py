"""Where a relayed robot's main thread spends its CPU in a run, by part of its tick.

    python benchmarks/tick_in_situ.py [--robots 100] [--range 0.2] [--duration 20] [--skip 8]

Runs ``swarm run`` of the Scale scenario (``scale.SCENARIO``: Voronoi, uniform density) with
``--robots`` robots at ``network.range`` ``--range``, no flag (relayed from 30 robots), with
every robot's ``agent.robot.Robot`` timed from inside: a ``sitecustomize`` module put first on
the run's ``PYTHONPATH`` wraps, in each process that imports it, the methods a tick calls and
adds up the CPU time of the calling thread (``time.thread_time_ns``) each takes:

* await: ``Robot._await_delivery``, the wait for the relay's message of the tick;
* commands: ``Robot._commands``, the heartbeat and any other command;
* receive: ``Robot._receive``, the relay's message parsed and taken in;
* law: ``RobotLogic.tick``, the control step;
* publish: ``Robot._publish``, the pose and the truth report encoded and put;
* the loop's own: the rest of ``Robot.loop``'s CPU, its waking and sleeping and bookkeeping.

Ticks of each robot's first ``--skip`` seconds (its start, and the swarm's: the others still
starting) are left out. What the wrappers themselves cost falls in "the loop's own", but for
one clock reading inside each part's span. The figures are a tick's mean over every robot, in microseconds, beside the
machine's reference step (``timing.reference_us``): compare them with ``tick_parts.py``'s hot
and cold times of the same parts to see what running among the other processes adds.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

import scale
import timing

PARTS = ("await", "commands", "receive", "law", "publish")

# Imported first by every Python process of the run (PYTHONPATH). Acts only where the probe's
# variable is set: wraps the tick's methods and writes each robot's totals when its loop ends.
SITECUSTOMIZE = '''
import os
if os.environ.get("SWARM_TICK_PROBE"):
    import functools, json, time
    from swarm_emulator.agent import logic, robot

    _out, _skip = os.environ["SWARM_TICK_PROBE"], float(os.environ["SWARM_TICK_PROBE_SKIP"])
    _clock, _totals, _since = time.thread_time_ns, {}, [None]

    def _timed(part, f):
        @functools.wraps(f)
        def timed(*args, **kw):
            on = _since[0] is not None and time.monotonic() >= _since[0]
            if on and "loop0" not in _totals:
                _totals["loop0"] = _clock()  # the thread's CPU at the end of the skipped start
            t = _clock()
            try:
                return f(*args, **kw)
            finally:
                if on:  # the wrapper's own work outside the part's span: the loop's own
                    _totals[part] = _totals.get(part, 0) + _clock() - t
                    if part == "publish" and not kw.get("final"):
                        _totals["ticks"] = _totals.get("ticks", 0) + 1
        return timed

    for _part, _cls, _name in (("await", robot.Robot, "_await_delivery"), ("commands", robot.Robot, "_commands"),
                               ("receive", robot.Robot, "_receive"), ("law", logic.RobotLogic, "tick"),
                               ("publish", robot.Robot, "_publish")):
        setattr(_cls, _name, _timed(_part, getattr(_cls, _name)))
    _loop = robot.Robot.loop

    def loop(self, *args, **kw):
        _since[0] = time.monotonic() + _skip
        try:
            return _loop(self, *args, **kw)
        finally:
            _totals["loop"] = _clock()  # the thread's CPU to here, less that before the skip
            with open(os.path.join(_out, f"robot-{self.id}.json"), "w") as f:
                json.dump(_totals, f)

    robot.Robot.loop = loop
'''


def measure(robots: int, rng: float, duration: float, skip: float, out: Path) -> dict:
    """Run the cell; the mean CPU a tick of each part over the robots, in microseconds."""
    probe, site = out / "probe", out / "site"
    probe.mkdir()
    site.mkdir()
    (site / "sitecustomize.py").write_text(textwrap.dedent(SITECUSTOMIZE))
    env = dict(os.environ, SWARM_TICK_PROBE=str(probe), SWARM_TICK_PROBE_SKIP=str(skip),
               PYTHONPATH=os.pathsep.join([str(site), *filter(None, [os.environ.get("PYTHONPATH")])]))
    argv = [sys.executable, "-m", "swarm_emulator.experiments.cli", "run", "--out", str(out / "run")]
    for s in scale.SCENARIO + [f"swarm.n_robots={robots}", f"network.range={rng:g}", f"run.duration_s={duration:g}"]:
        argv += ["--set", s]
    with open(out / "run.log", "wb") as log:
        rc = subprocess.run(argv, env=env, stdout=log, stderr=subprocess.STDOUT).returncode
    if rc != 0:
        raise SystemExit(f"tick_in_situ: swarm run exited {rc}; its output: {out / 'run.log'}")
    files = sorted(probe.glob("robot-*.json"))
    if not files:
        raise SystemExit(f"tick_in_situ: no robot wrote its figures to {probe} (the robot's methods renamed?)")
    per_tick: dict[str, list[float]] = {p: [] for p in (*PARTS, "the loop's own")}
    for f in files:
        t = json.loads(f.read_text())
        ticks = t.get("ticks", 0)
        if not ticks or "loop0" not in t:
            continue
        parts = {p: t.get(p, 0) / ticks / 1e3 for p in PARTS}
        for p, us in parts.items():
            per_tick[p].append(us)
        per_tick["the loop's own"].append((t["loop"] - t["loop0"]) / ticks / 1e3 - sum(parts.values()))
    summary = json.loads((out / "run" / "summary.json").read_text())
    return {"robots": len(per_tick["law"]), "per_tick": {p: sum(v) / len(v) for p, v in per_tick.items() if v},
            "fidelity": summary.get("fidelity", {}).get("verdict", "-")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, default=100)
    ap.add_argument("--range", type=float, default=0.2, dest="rng", help="network.range")
    ap.add_argument("--duration", type=float, default=20.0, help="run.duration_s")
    ap.add_argument("--skip", type=float, default=8.0, help="seconds of each robot's start left out")
    ap.add_argument("--out", type=Path, help="keep the run here (default: a temporary directory)")
    a = ap.parse_args()
    if not 0 <= a.skip < a.duration:
        ap.error(f"--skip must be in [0, --duration = {a.duration:g}), got {a.skip:g}")
    with timing.report(reference=True):
        if a.out:
            a.out.mkdir(parents=True)
            got = measure(a.robots, a.rng, a.duration, a.skip, a.out)
        else:
            with tempfile.TemporaryDirectory(prefix="tick-in-situ-") as d:
                got = measure(a.robots, a.rng, a.duration, a.skip, Path(d))
        print(f"{got['robots']} robots at range {a.rng:g}, fidelity {got['fidelity']}: "
              "a tick's main-thread CPU by part, mean over the robots")
        print("| part | us a tick |\n|---|---|")
        for part, us in got["per_tick"].items():
            print(f"| {part} | {us:.0f} |")
        print(f"| all | {sum(got['per_tick'].values()):.0f} |")


if __name__ == "__main__":
    main()
