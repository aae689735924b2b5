"""How the multi-process emulator scales with the number of robot processes, next to raw zenoh.

    python benchmarks/scale.py [--sizes 10,30,50,100,150,200] [--ranges full,0.3]
                               [--extra 200@0.2] [--transports auto]
                               [--duration 20] [--out DIR] [--no-floor]

Each cell is a real ``swarm run`` (its own router, the supervisor, one process per robot, all on
127.0.0.1) of the Voronoi law on a uniform density at gain 4, 10 Hz, ideal link, for
``--duration`` seconds of run time (``run.tolerance = 1e-12``, so no run ends early by
converging). While it runs, every process the runner started (``pids.json``) is
sampled from ``/proc`` once a second; CPU is taken over the run's second half, when start-up is
long over. Per cell it prints

* the late-tick fraction (ticks that started after their deadline, over all ticks of all robots),
* the measured pose delay (mean, p50, p99) on the ideal link: transport, router, polling, load,
* CPU of a robot process (mean, in % of one core), its RSS, the supervisor's and the router's CPU,
* the start-up time (``swarm run`` to t0) and whether the run completed with every robot alive;
* how busy the host's cores were (``/proc/stat``, every process) from launch to t0 and in the
  run's second half;
* the run's own verdict on itself (``supervisor.fidelity``): the intrinsic delay (measured
  beyond the configured, here none) and ``ok`` or ``degraded``.

Each cell runs once per transport of ``--transports``: ``auto`` (the default: ``swarm run``
with no flag, which relays from ``netmodel.settings.AUTO_RELAY_FROM`` robots on), ``relay``
(``--relay``: a slot's poses in one message, ``netmodel.relay``; the relay's CPU is printed next
to the router's) and ``direct`` (``network.transport = "direct"``: each pose its own zenoh
message to every robot that subscribes to it). One transport takes about 9 minutes.

Machines of this kind differ 2-3x in speed from one session to the next, so the benchmark first
times a stated reference, one robot's Voronoi step (``control.robot_control``, 10 neighbours,
uniform density, 100^2; ``timing.reference_us``) as a median of 400 calls, and prints it above
the table with the machine and the load average: tables of two machines compare through it.

Once a size fails for a topology, the larger sizes of that topology are not run (each would
spend its start-up timeout collapsing); the ``--extra`` cells always are.

With the floor on, each full-topology size is also measured with raw zenoh: as many bare client
processes as robots, each putting a 40-byte payload at 10 Hz on its own key and subscribing to all
(the same fan-out as a full topology), through the same Python router, timestamping arrivals in a
zenoh callback. The ratios are the emulator's mean delay over the floor's, and a robot's CPU
over a bare client's.

Everything a cell wrote is kept under ``--out`` (default: a temporary directory).

Rows of docs/benchmarks.md: ``scale-10``, ``scale-30``, ``scale-100``, ``scale-100-range``,
``scale-200``, ``scale-direct``, ``direct-vs-relay`` and ``per-host`` (``benchmarks/run.py``;
``per-host`` sets robot processes at 10, 100 and 200 beside bare clients that wake once a tick,
:func:`tick_peer`).
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import tomllib
from pathlib import Path

import msgpack

import timing
from swarm_emulator.netmodel import session, wire

SCENARIO = ['control.law="voronoi"', "control.gain=4.0", 'environment.density="uniform"',
            "run.tolerance=1e-12", "run.startup_timeout_s=60"]


# ---- /proc sampling ---------------------------------------------------------------------------

class ProcSampler(threading.Thread):
    """Samples CPU and RSS of the processes listed in the run's ``pids.json`` once a second, and
    the CPU of each one's main thread."""

    def __init__(self, run_dir: Path):
        super().__init__(daemon=True)
        self.run_dir, self.done = run_dir, threading.Event()
        self.samples: list[tuple[float, dict[str, tuple[float, float, float]]]] = []  # cpu, rss, main
        self.host: list[tuple[float, tuple[int, int]]] = [(time.monotonic(), timing.host_jiffies())]

    def _processes(self) -> dict[str, int]:
        try:
            return json.loads((self.run_dir / "pids.json").read_text())
        except (OSError, ValueError):  # not written yet, or being rewritten
            return {}

    def run(self) -> None:
        while not self.done.wait(1.0):
            now, row = time.monotonic(), {}
            for name, pid in self._processes().items():
                cpu, rss, main = timing.cpu_s(pid), timing.rss_mb(pid), timing.cpu_s(pid, main_thread=True)
                if cpu is not None and rss is not None and main is not None:
                    row[name] = (cpu, rss, main)
            self.samples.append((now, row))
            self.host.append((now, timing.host_jiffies()))

    def host_busy(self, since: float, until: float = math.inf) -> float:
        """The busy share of the host's cores between the samples nearest ``since`` and
        ``until`` (every process, not only the run's)."""
        inside = [j for t, j in self.host if since <= t <= until]
        if len(inside) < 2:
            return math.nan
        (busy0, all0), (busy1, all1) = inside[0], inside[-1]
        return (busy1 - busy0) / (all1 - all0) if all1 > all0 else math.nan

    def cpu_share(self, name_prefix: str, since: float, main_thread: bool = False) -> list[float]:
        """Each matching process's CPU (fraction of a core; of its main thread alone with
        ``main_thread``) between ``since`` and the last sample at which it was alive."""
        later = [(t, row) for t, row in self.samples if t >= since]
        if len(later) < 2:
            return []
        (t0, first), shares, k = later[0], [], 2 if main_thread else 0
        for name, sample in first.items():
            if not name.startswith(name_prefix):
                continue
            cpu0 = sample[k]
            alive = [(t, row[name][k]) for t, row in later if name in row]
            if len(alive) >= 2 and alive[-1][0] > t0:
                shares.append((alive[-1][1] - cpu0) / (alive[-1][0] - t0))
        return shares

    def rss(self, name_prefix: str) -> list[float]:
        peak: dict[str, float] = {}
        for _, row in self.samples:
            for name, (_, rss, _) in row.items():
                if name.startswith(name_prefix):
                    peak[name] = max(peak.get(name, 0.0), rss)
        return list(peak.values())


# ---- one emulator cell -------------------------------------------------------------------------

def emulator_cell(out: Path, n: int, rng: float | None, duration: float, transport: str) -> dict:
    run_dir = out / f"run-{n}-{'full' if rng is None else f'r{rng:g}'}-{transport}"
    sets = SCENARIO + [f"swarm.n_robots={n}", f"run.duration_s={duration:g}"]
    if rng is not None:
        sets.append(f"network.range={rng:g}")
    if transport == "direct":
        sets.append('network.transport="direct"')
    argv = [sys.executable, "-m", "swarm_emulator.experiments.cli", "run", "--out", str(run_dir),
            *(["--relay"] if transport == "relay" else [])]
    for s in sets:
        argv += ["--set", s]
    sampler = ProcSampler(run_dir)
    started = time.monotonic()
    sampler.start()
    with open(out / f"{run_dir.name}.log", "wb") as log:
        rc = subprocess.run(argv, stdout=log, stderr=subprocess.STDOUT).returncode
    sampler.done.set()
    sampler.join()
    summary = {}
    if (run_dir / "summary.json").exists():
        summary = json.loads((run_dir / "summary.json").read_text())
    # the steady window: from half-way through the run time (t0 = launch + start-up)
    t0 = started + (summary.get("startup_s") or 0.0)
    steady = t0 + duration / 2
    robots = sampler.cpu_share("robot ", steady)
    mains = sampler.cpu_share("robot ", steady, main_thread=True)  # the rest is zenoh's thread
    fidelity = summary.get("fidelity") or {}
    fig = fidelity.get("figures", {})
    chosen = "?"
    if (run_dir / "config.toml").exists():  # the transport the run resolved (auto: by its size)
        chosen = tomllib.loads((run_dir / "config.toml").read_text())["network"]["transport"]
    row = {
        "n": n, "topology": "full" if rng is None else f"range {rng:g}", "status": rc,
        "transport": transport if transport == chosen else f"{transport}: {chosen}",
        "intrinsic_mean_ms": fig.get("intrinsic_delay_mean_ms"),
        "intrinsic_p99_ms": fig.get("intrinsic_delay_p99_ms"),
        "fidelity": fidelity.get("verdict", "-"),
        "completed": rc == 0 and len(summary.get("alive", [])) == n,
        "late": summary.get("late_ticks", 0) / max(1, summary.get("ticks", 0)),
        "delay_mean_ms": summary.get("delay_mean_ms"), "delay_p50_ms": summary.get("delay_p50_ms"),
        "delay_p99_ms": summary.get("delay_p99_ms"),
        "received_per_robot_s": summary.get("received", 0) / n / max(1e-9, summary.get("t_end", 0)
                                                                     + summary.get("startup_s", 0)),
        "robot_cpu": statistics.fmean(robots) if robots else math.nan,
        "robot_main_cpu": statistics.fmean(mains) if mains else math.nan,
        "robot_rss_mb": statistics.fmean(sampler.rss("robot ")) if sampler.rss("robot ") else math.nan,
        "supervisor_cpu": sum(sampler.cpu_share("supervisor", steady)) or math.nan,
        "router_cpu": sum(sampler.cpu_share("router", steady)) or math.nan,
        "relay_cpu": sum(sampler.cpu_share("relay", steady)) or math.nan,
        "startup_s": summary.get("startup_s"),
        "host_busy_startup": sampler.host_busy(-math.inf, t0), "host_busy": sampler.host_busy(steady),
        "failed": summary.get("failed") or ("" if rc == 0 else _last_line(out / f"{run_dir.name}.log")),
    }
    return row


def _last_line(path: Path) -> str:
    lines = [x for x in path.read_text(errors="replace").splitlines() if x.strip()]
    return lines[-1][:120] if lines else ""


# ---- the raw zenoh floor -----------------------------------------------------------------------

def floor_peer(i: int, endpoint: str, start: float, duration: float) -> None:
    """One bare client: put at 10 Hz on its own key from ``start`` (Unix time) for
    ``duration`` seconds, timestamp every other client's puts sent in that window, print stats."""
    import zenoh
    z = zenoh.open(session.config("client", connect=[endpoint]))
    delays: list[float] = []
    own = f"floor/{i}"

    def arrived(sample) -> None:
        sent = msgpack.unpackb(sample.payload.to_bytes())["t"]
        if start <= sent < start + duration and str(sample.key_expr) != own:
            delays.append(time.time() - sent)

    sub = z.declare_subscriber("floor/*", zenoh.handlers.Callback(arrived))
    pub = z.declare_publisher(own)
    deadline = time.monotonic()
    cpu0 = None
    while time.time() < start + duration:
        if cpu0 is None and time.time() >= start:
            cpu0 = time.process_time()
        pub.put(wire.encode_pose(i, 0, time.time(), (0.5, 0.5)))
        deadline += 0.1
        time.sleep(max(0.0, deadline - time.monotonic()))
    cpu = (time.process_time() - (cpu0 or 0.0)) / duration
    sub.undeclare()
    pub.undeclare()
    z.close()
    print(json.dumps({"delays": delays, "cpu": cpu}))


def tick_peer(i: int, endpoint: str, start: float, duration: float, n: int) -> None:
    """One bare client as a relayed robot's floor: it wakes once a tick (10 Hz, on the clock's
    grid), takes what came (the one message its neighbour i + 1 put), puts one pose-sized
    payload and sleeps; prints its CPU (every thread) over the window."""
    import zenoh
    z = zenoh.open(session.config("client", connect=[endpoint]))
    sub = z.declare_subscriber(f"tick/{(i + 1) % n}", zenoh.handlers.RingChannel(16))
    pub = z.declare_publisher(f"tick/{i}")
    payload = wire.encode_pose(i, 0, time.time(), (0.5, 0.5))
    got, cpu0 = 0, None
    deadline = time.monotonic() + (0.1 - time.time() % 0.1)
    while time.time() < start + duration:
        time.sleep(max(0.0, deadline - time.monotonic()))
        deadline += 0.1
        if cpu0 is None and time.time() >= start:
            cpu0, got = time.process_time(), 0
        while sub.try_recv() is not None:
            got += 1
        pub.put(payload)
    cpu = (time.process_time() - (cpu0 or 0.0)) / duration
    sub.undeclare()
    pub.undeclare()
    z.close()
    print(json.dumps({"cpu": cpu, "received": got}))


def peers_through_a_router(out: Path, name: str, n: int, duration: float, flag: str, *extra: str) -> list[dict]:
    """Run ``n`` bare client processes (``scale.py FLAG i ENDPOINT START DURATION *extra``)
    through one router of their own; each one's printed JSON."""
    from swarm_emulator.experiments.run import children, runner
    d = out / name
    d.mkdir(parents=True, exist_ok=True)
    router = runner.start_local_router(d)
    peers = []
    start = time.time() + 5.0 + 0.05 * n  # every client up and subscribed before it counts
    try:
        for i in range(n):
            peers.append(subprocess.Popen(
                [sys.executable, __file__, flag, str(i), router.endpoint, repr(start), str(duration), *extra],
                stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, start_new_session=True))
        return [json.loads(p.communicate(timeout=duration + 120)[0] or b"{}") for p in peers]
    finally:
        children.stop_all([children.Child(f"{name} {i}", p, d / "peers.log") for i, p in enumerate(peers)])
        children.stop_all([router])


def tick_floor_cell(out: Path, n: int, duration: float) -> dict:
    """``n`` :func:`tick_peer` clients through one router: their mean CPU and messages taken."""
    results = peers_through_a_router(out, f"tick-floor-{n}", n, duration, "--tick-peer", str(n))
    return {"n": n, "cpu": statistics.fmean(r.get("cpu", math.nan) for r in results),
            "received": sum(r.get("received", 0) for r in results) / (n * 10 * duration)}


def floor_cell(out: Path, n: int, duration: float) -> dict:
    results = peers_through_a_router(out, f"floor-{n}", n, duration, "--floor-peer")
    delays = sorted(x for r in results for x in r.get("delays", []))
    expected = n * (n - 1) * 10 * duration
    return {"n": n, "received": len(delays) / expected if expected else math.nan,
            "mean_ms": 1e3 * statistics.fmean(delays) if delays else math.nan,
            "p99_ms": 1e3 * delays[int(0.99 * (len(delays) - 1))] if delays else math.nan,
            "cpu": statistics.fmean(r.get("cpu", math.nan) for r in results)}


# ---- the report --------------------------------------------------------------------------------

def _f(x, fmt: str) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, fmt)


def _div(a, b):
    return a / b if a is not None and b and not (isinstance(a, float) and math.isnan(a)) else None


HEAD = ("| transport | robots | topology | completed | late ticks | delay mean / p50 / p99 ms | floor mean / p99 ms "
        "| delay / floor | received per robot /s | robot CPU % (RSS MB) | bare client CPU % | robot / bare client CPU "
        "| supervisor CPU % | router (relay) CPU % | start-up s | host busy % start-up / steady "
        "| intrinsic delay mean / p99 ms | fidelity |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")


def measure(out: Path, cells: list[tuple], extra: list[tuple], duration: float, floor_duration: float,
            floor: bool = True, show: bool = True) -> tuple[list[dict], dict[int, dict]]:
    """Run the cells (n, range or None, transport), the floor of each full-topology size first;
    once a size fails for a (topology, transport), its larger sizes are not run unless in
    ``extra``. Prints the table's lines as they come if ``show``."""
    out.mkdir(parents=True, exist_ok=True)
    floors = {} if not floor else {
        n: floor_cell(out, n, floor_duration) for n in sorted({n for n, r, _ in cells if r is None})}
    if show:
        print(HEAD)
    collapsed: dict[tuple, int] = {}  # (topology, transport) -> the size at which it failed
    rows = []
    for n, rng, transport in cells:
        if (rng, transport) in collapsed and n > collapsed[rng, transport] and (n, rng, transport) not in extra:
            if show:
                print(f"| {transport} | {n} | {'full' if rng is None else f'range {rng:g}'} | not run: "
                      f"{collapsed[rng, transport]} robots already failed |" + " - |" * 14, flush=True)
            continue
        r = emulator_cell(out, n, rng, duration, transport)
        rows.append(r)
        if not r["completed"]:
            collapsed.setdefault((rng, transport), n)
        fl = floors.get(n) if rng is None else None
        r["floor"] = fl
        r["delay_ratio"] = _div(r["delay_mean_ms"], fl and fl["mean_ms"])
        r["cpu_ratio"] = _div(r["robot_cpu"], fl and fl["cpu"])
        if show:
            print(f"| {r['transport']} | {n} | {r['topology']} | {'yes' if r['completed'] else 'no: ' + str(r['failed'])} "
                  f"| {100 * r['late']:.2f} % | {_f(r['delay_mean_ms'], '.1f')} / {_f(r['delay_p50_ms'], '.1f')} / "
                  f"{_f(r['delay_p99_ms'], '.1f')} | "
                  f"{(_f(fl['mean_ms'], '.1f') + ' / ' + _f(fl['p99_ms'], '.1f')) if fl else '-'} | "
                  f"{_f(r['delay_ratio'], '.1f')} | {r['received_per_robot_s']:.0f} | {_f(100 * r['robot_cpu'], '.1f')} "
                  f"({_f(r['robot_rss_mb'], '.0f')}) | {_f(fl and 100 * fl['cpu'], '.1f')} | {_f(r['cpu_ratio'], '.2f')} "
                  f"| {_f(100 * r['supervisor_cpu'], '.0f')} | "
                  f"{_f(100 * r['router_cpu'], '.0f')}{' (' + _f(100 * r['relay_cpu'], '.0f') + ')' if 'relay' in r['transport'] else ''} "
                  f"| {_f(r['startup_s'], '.1f')} | {_f(100 * r['host_busy_startup'], '.0f')} / {_f(100 * r['host_busy'], '.0f')} "
                  f"| {_f(r['intrinsic_mean_ms'], '.1f')} / {_f(r['intrinsic_p99_ms'], '.1f')} "
                  f"| {r['fidelity']} |", flush=True)
    if show:
        for n, fl in floors.items():
            print(f"\nfloor, {n} bare clients: {100 * fl['received']:.1f} % of puts received, "
                  f"client CPU {100 * fl['cpu']:.1f} %", end="")
        print()
    return rows, floors


# ---- the rows of docs/benchmarks.md ------------------------------------------------------------

def _cell_text(r: dict) -> str:
    if not r["completed"]:
        return f"{r['n']} robots ({r['transport']}, {r['topology']}): did not complete ({r['failed']})"
    return (f"robot {_f(100 * r['robot_cpu'], '.1f')} % of a core, delay {_f(r['delay_mean_ms'], '.1f')} ms "
            f"(p99 {_f(r['delay_p99_ms'], '.0f')}), late ticks {100 * r['late']:.2f} %, start-up "
            f"{_f(r['startup_s'], '.1f')} s, fidelity {r['fidelity']}")


def _estimate(n: int, rng: float | None) -> float:
    """capacity's estimate of the cores the run's robots ask for (relayed: from 30 robots)."""
    from swarm_emulator.experiments import config as C
    from swarm_emulator.experiments.run import capacity
    from swarm_emulator.netmodel.settings import AUTO_RELAY_FROM

    sets = SCENARIO + [f"swarm.n_robots={n}"] + ([f"network.range={rng:g}"] if rng is not None else [])
    return capacity.estimate(C.load(None, sets), relay=n >= AUTO_RELAY_FROM).cores_needed


def row(n: int, rng: float | None = None, base: int | None = None, duration: float = 20.0,
        out: Path | None = None) -> dict:
    """scale-N: N robots, no transport flag, full topology (with its floor) or at a range
    (against the ``base``-robot run of the same range if given)."""
    out = out or Path(tempfile.mkdtemp(prefix="bench-scale-"))
    cells = ([(base, rng, "auto")] if base else []) + [(n, rng, "auto")]
    rows, _ = measure(out, cells, cells, duration, 8.0, floor=rng is None)
    r = rows[-1]
    est = _estimate(n, rng)
    ratio = [f"capacity's estimate {est:.1f} cores"]
    if r.get("cpu_ratio") is not None:
        ratio.insert(0, f"robot / bare client CPU {r['cpu_ratio']:.2f}, delay / floor {r['delay_ratio']:.1f}")
    if base:
        b = rows[0]
        ratio.insert(0, f"start-up {_f(_div(r['startup_s'], b['startup_s']), '.2f')}x, intrinsic delay "
                        f"{_f(_div(r['intrinsic_mean_ms'], b['intrinsic_mean_ms']), '.1f')}x the {base}-robot run's")
    fl = r.get("floor")
    figure = f"{r['transport']}: " + _cell_text(r) + (
        f"; bare clients {100 * fl['cpu']:.1f} %, floor delay {fl['mean_ms']:.1f} ms" if fl else "")
    return {"figure": figure, "ratio": "; ".join(ratio),
            "values": {k: r[k] for k in ("robot_cpu", "delay_mean_ms", "delay_p99_ms", "late", "startup_s",
                                         "cpu_ratio", "delay_ratio", "host_busy") if isinstance(r.get(k), (int, float))}
            | {"estimate_cores": est}}


def row_per_host(sizes=(10, 100, 200), rng: float = 0.2, bare: int = 100, duration: float = 20.0,
                 out: Path | None = None) -> dict:
    """per-host: robot processes on this host at ``rng`` with no flag (relayed from 30), by size,
    beside ``bare`` :func:`tick_peer` clients (a robot's floor: one message in, one out, one
    wake-up a tick) in the same run: per-robot CPU (and its main thread's: the rest is zenoh's),
    each run's intrinsic delay against the smallest run's, and each fidelity verdict."""
    out = out or Path(tempfile.mkdtemp(prefix="bench-scale-"))
    floor = tick_floor_cell(out, bare, 8.0)
    cells = [(n, rng, "auto") for n in sizes]
    rows, _ = measure(out, cells, cells, duration, 8.0, floor=False)
    base = rows[0]
    figure = "; ".join(
        f"{r['n']}: robot {_f(100 * r['robot_cpu'], '.2f')} % (its main thread {_f(100 * r['robot_main_cpu'], '.2f')} %; "
        f"relay {_f(100 * r['relay_cpu'], '.0f')} %, "
        f"supervisor {_f(100 * r['supervisor_cpu'], '.0f')} %, router {_f(100 * r['router_cpu'], '.0f')} %), "
        f"host busy {_f(100 * r['host_busy'], '.0f')} % (start-up {_f(100 * r['host_busy_startup'], '.0f')} %), "
        f"intrinsic delay {_f(r['intrinsic_mean_ms'], '.1f')} ms, {r['fidelity']}"
        + ("" if r["completed"] else f" (did not complete: {r['failed']})") for r in rows)
    figure += f"; {bare} bare clients {_f(100 * floor['cpu'], '.2f')} % each"
    ratio = "; ".join(
        [f"robot / bare client CPU: " + ", ".join(f"{r['n']}: {_f(_div(r['robot_cpu'], floor['cpu']), '.2f')}"
                                                  for r in rows)]
        + [f"intrinsic delay / the {base['n']}-robot run's: " + ", ".join(
            f"{r['n']}: {_f(_div(r['intrinsic_mean_ms'], base['intrinsic_mean_ms']), '.1f')}x" for r in rows[1:])])
    values = {"bare_cpu": floor["cpu"]}
    for r in rows:
        values |= {f"robot_cpu_{r['n']}": r["robot_cpu"], f"intrinsic_mean_ms_{r['n']}": r["intrinsic_mean_ms"]}
    return {"figure": figure, "ratio": ratio,
            "values": {k: v for k, v in values.items() if isinstance(v, (int, float))}}


def row_direct(sizes=(10, 30, 50), duration: float = 20.0, out: Path | None = None) -> dict:
    """scale-direct: every pose its own message, full topology, by size."""
    out = out or Path(tempfile.mkdtemp(prefix="bench-scale-"))
    cells = [(n, None, "direct") for n in sizes]
    rows, _ = measure(out, cells, [], duration, 8.0)
    done = [r for r in rows if r["completed"]]
    failed = [r["n"] for r in rows if not r["completed"]]
    figure = (", ".join(f"{r['n']}: {_f(100 * r['robot_cpu'], '.1f')} %" for r in done) + " of a core a robot"
              + (f"; {failed[0]} robots do not complete" if failed else ""))
    return {"figure": figure,
            "ratio": "delay / floor " + ", ".join(f"{r['n']}: {_f(r['delay_ratio'], '.1f')}" for r in done),
            "values": {f"robot_cpu_{r['n']}": r["robot_cpu"] for r in done}}


def row_transports(n: int = 10, duration: float = 20.0, out: Path | None = None) -> dict:
    """direct-vs-relay: n robots on the full topology, each transport forced."""
    out = out or Path(tempfile.mkdtemp(prefix="bench-scale-"))
    rows, _ = measure(out, [(n, None, "relay"), (n, None, "direct")], [], duration, 8.0, floor=False)
    relay, direct = rows
    return {"figure": f"relayed: delay {_f(relay['delay_mean_ms'], '.1f')} ms, robot "
                      f"{_f(100 * relay['robot_cpu'], '.1f')} % + the relay's {_f(100 * relay['relay_cpu'], '.0f')} %; "
                      f"direct: {_f(direct['delay_mean_ms'], '.1f')} ms, {_f(100 * direct['robot_cpu'], '.1f')} %",
            "ratio": f"relayed / direct: robot CPU {_f(_div(relay['robot_cpu'], direct['robot_cpu']), '.2f')}, "
                     f"delay {_f(_div(relay['delay_mean_ms'], direct['delay_mean_ms']), '.2f')}",
            "values": {"relay_robot_cpu": relay["robot_cpu"], "direct_robot_cpu": direct["robot_cpu"],
                       "relay_cpu": relay["relay_cpu"], "relay_delay_ms": relay["delay_mean_ms"],
                       "direct_delay_ms": direct["delay_mean_ms"]}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="10,30,50,100,150,200", help="robot counts (comma-separated)")
    parser.add_argument("--ranges", default="full,0.3", help="'full' and/or network.range values")
    parser.add_argument("--extra", default="200@0.2", help="more cells N@RANGE, comma-separated ('' for none)")
    parser.add_argument("--transports", default="auto",
                        help="'auto' (no flag: the run chooses), 'direct' (every pose its own "
                             "message) and/or 'relay' (swarm run --relay)")
    parser.add_argument("--duration", type=float, default=20.0, help="run time of each cell, seconds")
    parser.add_argument("--floor-duration", type=float, default=8.0, help="measured seconds of each floor cell")
    parser.add_argument("--no-floor", action="store_true", help="skip the raw zenoh floor")
    parser.add_argument("--out", type=Path, help="keep everything here (default: a temp dir)")
    parser.add_argument("--floor-peer", nargs=4, help=argparse.SUPPRESS)
    parser.add_argument("--tick-peer", nargs=5, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.floor_peer:
        i, endpoint, start, duration = args.floor_peer
        floor_peer(int(i), endpoint, float(start), float(duration))
        return
    if args.tick_peer:
        i, endpoint, start, duration, n = args.tick_peer
        tick_peer(int(i), endpoint, float(start), float(duration), int(n))
        return
    out = args.out or Path(tempfile.mkdtemp(prefix="bench-scale-"))
    transports = args.transports.split(",")
    cells = [(int(n), None if r == "full" else float(r), t)
             for t in transports for r in args.ranges.split(",") for n in args.sizes.split(",")]
    extra = [(int(x.split("@")[0]), float(x.split("@")[1]), t)
             for t in transports for x in args.extra.split(",") if x]
    with timing.report(reference=True):
        measure(out, cells + extra, extra, args.duration, args.floor_duration, floor=not args.no_floor)
        print(f"\nrun directories: {out}")


if __name__ == "__main__":
    main()
