"""What a step of ``swarm sim`` costs at large swarms, against the geometry of the same positions;
and the figure-5 run's CPU time.

    python benchmarks/sim.py 100 3 --set network.range=0.3
    python benchmarks/sim.py 100 3 --set 'network.topology="full"'
    python benchmarks/sim.py 1000 2 --set 'network.topology="full"' --set environment.resolution=50
    python benchmarks/sim.py --fig5 [--repeats 3]

Runs the Voronoi law (``control.law = "voronoi"``, a tolerance no run reaches) for the given
number of robots and simulated seconds and prints CPU times (``time.process_time``, so that
other work on a shared machine inflates them less than wall time).

After ``--warmup`` untimed runs (a process's first run also pays one-time costs, such as the
imports rerun makes at its first log), ``--repeats`` runs timed per tick and per sample only
(no wrapper per robot):

* **step**: the CPU time of a simulated step after t = 0, a tick with control steps plus a
  sample (one per tick at the default rates), each averaged over its kind;
* **reference**: ``control.all_controls(P, law, grid)`` then ``control.cost(P, law, grid)``
  for the positions P of every sample of the same run, timed right after that sample with the
  kept tessellation set aside (so the pair computes one tessellation and one integral pass,
  as the simulator does on the full topology, and the run goes on with its own cache);
* their ratio (the figure docs/benchmarks.md shows); and, for comparison, the ratio to the two
  timed each from a cold cache (two tessellations: the looser reading);
* the step's own geometry: the CPU time spent inside ``control.robot_control`` (a robot
  that computes its own cell, as on a range-limited network), ``full_knowledge_controls``
  (the batched Voronoi steps) and ``control.cost`` during the step, and the step's ratio to
  it: on the full topology about the reference, at a range the cells of every robot's own
  view, which the one-tessellation reference leaves out.

Then one more run, timed part by part (the wrappers per robot add their own cost), says
where a tick goes (``--no-breakdown`` skips it):

* network: ``_deliver`` (the topology for all pairs, counting, hand-overs or per-pose offers)
  and ``_take_polled`` or ``_take_handed`` (releases into the neighbour tables);
* ``RobotLogic.tick``: the neighbour table's staleness pass plus the control step, and of that
  ``control.robot_control``, the geometry of a robot that computes its own cell (a
  range-limited view);
* the supervisor's sample (H_alpha over the swarm, records, merged counters), and of that
  ``control.cost`` and the recording.

Ticks include the warm-up before t = 0, in which robots only publish (no control step).

``--fig5``: the default scenario (figure 5: 10 robots, alpha = -1, 40 simulated s), the CPU
time of ``simulate()``: the process's first run, then the median of ``--repeats`` warm ones.

Rows of docs/benchmarks.md: ``sim-100-full``, ``sim-100-range``, ``sim-1000-full`` and
``sim-fig5`` (``benchmarks/run.py``).
"""

from __future__ import annotations

import argparse
import collections
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

import timing
from geometry import cold
from swarm_emulator.agent import control, logic, voronoi
from swarm_emulator.experiments import config as C
from swarm_emulator.experiments.run import sim
from swarm_emulator.supervisor import records


def _wrap(owner, name: str, before=None, after=None):
    """Replace owner.name by a wrapper calling ``before(*a)`` and ``after(dt, *a)`` around
    it; returns a function that puts the original back."""
    f = getattr(owner, name)

    def wrapper(*a, **k):
        if before is not None:
            before(*a)
        t0 = time.process_time()
        try:
            return f(*a, **k)
        finally:
            dt = time.process_time() - t0
            if after is not None:
                after(dt, *a)
    setattr(owner, name, wrapper)
    return lambda: setattr(owner, name, f)


def reference_cost(P: np.ndarray, law: control.Law, grid) -> tuple[float, float]:
    """CPU seconds of ``all_controls(P)`` then ``cost(P)`` from a cold tessellation cache
    (the cost reuses the controls' tessellation, as in a step), and of the two each from a
    cold cache (two tessellations); the caches are put back as they were."""
    kept = voronoi._last_tessellation, voronoi._last_integrals
    try:
        cold()
        t0 = time.process_time()
        control.all_controls(P, law, grid)
        control.cost(P, law, grid)
        shared = time.process_time() - t0
        cold()
        t0 = time.process_time()
        control.all_controls(P, law, grid)
        cold()
        control.cost(P, law, grid)
        return shared, time.process_time() - t0
    finally:
        voronoi._last_tessellation, voronoi._last_integrals = kept


GEOMETRY = ("robot_control", "full_knowledge_controls", "cost")  # agent.control's


def headline(cfg) -> dict:
    """One run timed per tick and per sample, with the reference at every sample, and the
    time the step spent in its own geometry (``GEOMETRY``)."""
    law = control.law_from_config(cfg.control)
    spent = collections.defaultdict(float)
    n = collections.Counter()
    ref: list[float] = []
    apart: list[float] = []
    inside: list[str | None] = [None]  # the kind of step under way, if timed

    def tick_starts(sim_, t, started):
        inside[0] = "tick" if started else None

    def sample_starts(sim_, t, index):
        inside[0] = "sample"

    def geometry_done(dt, *a):
        if inside[0] is not None:
            spent[f"geometry_{inside[0]}"] += dt

    def tick_done(dt, sim_, t, started):
        inside[0] = None
        if started:
            spent["tick"] += dt
            n["tick"] += 1

    def sample_done(dt, sim_, t, index):
        inside[0] = None
        spent["sample"] += dt
        n["sample"] += 1
        P = np.array([r.pos for _, r in sorted(sim_.robots.items())], float).reshape(-1, 2)
        if len(P) > 1:
            shared, each = reference_cost(P, law, sim_.grid)
            ref.append(shared)
            apart.append(each)

    undo = [_wrap(sim._Simulation, "_tick", before=tick_starts, after=tick_done),
            _wrap(sim._Simulation, "_sample", before=sample_starts, after=sample_done),
            *(_wrap(control, name, after=geometry_done) for name in GEOMETRY)]
    try:
        t0 = time.process_time()
        with tempfile.TemporaryDirectory() as out:
            s = sim.simulate(cfg, Path(out))
        total = time.process_time() - t0
    finally:
        for u in undo:
            u()
    step = spent["tick"] / max(n["tick"], 1) + spent["sample"] / max(n["sample"], 1)
    own = spent["geometry_tick"] / max(n["tick"], 1) + spent["geometry_sample"] / max(n["sample"], 1)
    reference = statistics.fmean(ref) if ref else float("nan")
    each = statistics.fmean(apart) if apart else float("nan")
    return {"summary": s, "total": total, "tick": spent["tick"] / max(n["tick"], 1),
            "sample": spent["sample"] / max(n["sample"], 1), "step": step,
            "reference": reference, "ratio": step / reference, "samples": n["sample"],
            "apart": each, "ratio_apart": step / each, "own": own, "ratio_own": step / own}


def breakdown(cfg) -> None:
    spent: dict[str, float] = collections.defaultdict(float)
    calls: collections.Counter = collections.Counter()

    def timed(key):
        def after(dt, *a):
            calls[key] += 1
            spent[key] += dt
        return after

    parts = [(sim._Simulation, "_tick", "tick, all robots"),
             (sim._Simulation, "_deliver", "- network: deliver"),
             (sim._Simulation, "_take_polled", "- network: take, pose by pose"),
             (sim._Simulation, "_take_handed", "- network: take, handed over"),
             (logic.RobotLogic, "tick", "- RobotLogic.tick"),
             (control, "robot_control", "  - of which robot_control (geometry)"),
             (sim._Simulation, "_sample", "supervisor sample"),
             (control, "cost", "- control.cost (geometry)"),
             (records.Recording, "log_state", "- recording")]
    undo = [_wrap(owner, name, after=timed(key)) for owner, name, key in parts]
    try:
        with tempfile.TemporaryDirectory() as out:
            sim.simulate(cfg, Path(out))
    finally:
        for u in reversed(undo):
            u()
    ticks, samples = calls["tick, all robots"], calls["supervisor sample"]
    print(f"  where it goes (one run timed part by part, {ticks} ticks, {samples} samples):")
    sampled = {"supervisor sample", "- control.cost (geometry)", "- recording"}
    for _, _, key in parts:
        per = samples if key in sampled else ticks
        print(f"    {key:40s} {spent[key]:8.3f} s  {1e3 * spent[key] / max(per, 1):8.2f} ms each "
              f"{'sample' if key in sampled else 'tick'}")


def scenario(n_robots: int, duration_s: float, sets: list[str]):
    return C.load(None, [f"swarm.n_robots={n_robots}", 'control.law="voronoi"',
                         f"run.duration_s={duration_s}", "run.tolerance=1e-12", *sets])


def measure(cfg, repeats: int = 3, warmup: int = 1) -> list[dict]:
    for _ in range(warmup):
        with tempfile.TemporaryDirectory() as out:
            sim.simulate(cfg, Path(out))
    return [headline(cfg) for _ in range(repeats)]


def fig5(repeats: int = 3) -> dict:
    """CPU seconds of ``simulate()`` of the default scenario: the first run, the warm median."""
    cpu = []
    for _ in range(repeats + 1):
        with tempfile.TemporaryDirectory() as out:
            t0 = time.process_time()
            s = sim.simulate(C.load(None, []), Path(out))
            cpu.append(time.process_time() - t0)
    return {"first": cpu[0], "warm": statistics.median(cpu[1:]), "steps": s["steps"]}


# ---- the rows of docs/benchmarks.md ------------------------------------------------------------

def row(n_robots: int, duration_s: float, sets: list[str], repeats: int = 3) -> dict:
    """sim-*: a step's CPU time and its ratio to the reference, medians over the runs."""
    runs = measure(scenario(n_robots, duration_s, sets), repeats)
    med = lambda key: statistics.median(r[key] for r in runs)  # noqa: E731
    return {"figure": f"step {1e3 * med('step'):.1f} ms, reference {1e3 * med('reference'):.1f} ms",
            "ratio": f"step / reference {med('ratio'):.2f} (step / its own geometry {med('ratio_own'):.2f})",
            "values": {"step_ms": 1e3 * med("step"), "reference_ms": 1e3 * med("reference"),
                       "ratio": med("ratio"), "ratio_own": med("ratio_own")}}


BODIES = ['swarm.dynamics="unicycle"', 'safety.filter="barrier"']  # and swarm.radius


def row_bodies(n_robots: int, duration_s: float, sets: list[str], radius: float, repeats: int = 3) -> dict:
    """bodies-*: a step of unicycles with bodies of ``radius`` behind the barrier (collisions
    counted) against a step of points with no filter, the same scenario otherwise, timed in
    turn in this process (a warm-up of each first); the ratio of the medians."""
    plain = scenario(n_robots, duration_s, sets)
    bodies = scenario(n_robots, duration_s, [*sets, *BODIES, f"swarm.radius={radius}"])
    for cfg in (plain, bodies):
        with tempfile.TemporaryDirectory() as out:
            sim.simulate(cfg, Path(out))
    runs = {"plain": [], "bodies": []}
    for _ in range(repeats):
        runs["plain"].append(headline(plain)["step"])
        runs["bodies"].append(headline(bodies)["step"])
    a, b = (statistics.median(runs[k]) for k in ("plain", "bodies"))
    return {"figure": f"step {1e3 * b:.1f} ms, points with no filter {1e3 * a:.1f} ms",
            "ratio": f"bodies / points {b / a:.2f}",
            "values": {"bodies_ms": 1e3 * b, "plain_ms": 1e3 * a, "ratio": b / a}}


def row_fig5(repeats: int = 3) -> dict:
    ref = timing.reference_us()
    f = fig5(repeats)
    return {"figure": f"{f['warm']:.2f} s of CPU ({f['steps']} steps; the median of {repeats} after one "
                      f"untimed run)",
            "ratio": f"beside the reference step, {ref:.0f} us",
            "values": {"warm_s": f["warm"], "reference_us": ref}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("n_robots", type=int, nargs="?")
    ap.add_argument("duration_s", type=float, nargs="?")
    ap.add_argument("--set", action="append", default=[], help="a scenario override, key=value")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs (default 3)")
    ap.add_argument("--warmup", type=int, default=1, help="untimed runs first (default 1)")
    ap.add_argument("--no-breakdown", action="store_true", help="skip the run timed part by part")
    ap.add_argument("--fig5", action="store_true", help="only the figure-5 run's CPU time")
    args = ap.parse_args()
    if args.fig5:
        with timing.report(reference=True):
            f = fig5(args.repeats)
            print(f"figure 5 ({f['steps']} steps): first run {f['first']:.3f} s of CPU, warm median "
                  f"{f['warm']:.3f} s ({args.repeats} runs)")
        return
    if args.n_robots is None or args.duration_s is None:
        ap.error("give N_ROBOTS DURATION_S, or --fig5")
    cfg = scenario(args.n_robots, args.duration_s, args.set)
    with timing.report():
        runs = measure(cfg, args.repeats, args.warmup)
        s = runs[0]["summary"]
        print(f"{args.n_robots} robots, {' '.join(args.set)}: {s['steps']} steps, "
              f"{runs[0]['samples']} samples; delivered {s['delivered']}, dropped_range "
              f"{s['dropped_range']}")
        for k, r in enumerate(runs):
            print(f"  run {k}: step {1e3 * r['step']:7.2f} ms (tick {1e3 * r['tick']:7.2f} + sample "
                  f"{1e3 * r['sample']:7.2f}), reference {1e3 * r['reference']:7.2f} ms, "
                  f"ratio {r['ratio']:5.2f}  (whole run {r['total']:.2f} s)")
        med = lambda key: statistics.median(r[key] for r in runs)  # noqa: E731
        print(f"  median: step {1e3 * med('step'):.2f} ms, reference (all_controls + cost) "
              f"{1e3 * med('reference'):.2f} ms, ratio step / reference {med('ratio'):.2f}")
        print(f"  (the two each from a cold cache, two tessellations: {1e3 * med('apart'):.2f} ms, "
              f"ratio {med('ratio_apart'):.2f})")
        print(f"  the step's own geometry ({', '.join(GEOMETRY)} inside it): {1e3 * med('own'):.2f} ms, "
              f"ratio step / own geometry {med('ratio_own'):.2f}")
        if not args.no_breakdown:
            breakdown(cfg)


if __name__ == "__main__":
    main()
