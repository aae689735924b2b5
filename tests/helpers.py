"""What several test modules share."""

import csv
import json
import subprocess
import sys
import time

import numpy as np

# The Voronoi optimum for uniform phi and 9 robots, H_V = 1/108.
GRID3 = np.array([(x, y) for x in (1 / 6, 0.5, 5 / 6) for y in (1 / 6, 0.5, 5 / 6)])

# Nine Voronoi robots near GRID3: the emulator's comparison with the simulator, which the runs
# over two routers, over a cluster and with a user's law repeat (see matches_simulation). A
# gain of 40 (k M_i dt = 0.44 on cells of mass 1/9) converges in 4.3 simulated s, 20 in 7.6.
NEAR_GRID3 = GRID3 + np.random.default_rng(1).uniform(-0.08, 0.08, GRID3.shape)
NEAR_GRID3_SCENARIO = ["swarm.n_robots=9", 'control.law="voronoi"', "control.gain=40",
                       'environment.density="uniform"', f"swarm.initial={NEAR_GRID3.tolist()}",
                       "run.tolerance=1e-3", "run.duration_s=40"]


def matches_simulation(emu: dict, cfg, sim_dir) -> dict:
    """Assert that the emulated run ``emu`` (its summary) converged where the simulation of
    ``cfg`` (run into ``sim_dir``) does: every robot alive and within 0.02 of its simulated
    final position. Returns the simulation's summary."""
    from swarm_emulator.experiments.run.sim import simulate  # the helpers of unit tests need none

    sim_dir.mkdir()
    ref = simulate(cfg, sim_dir)
    n = cfg.swarm.n_robots
    assert emu["converged"] and ref["converged"] and emu["alive"] == list(range(n))
    a = np.array([emu["final_positions"][str(i)] for i in range(n)])
    b = np.array([ref["final_positions"][str(i)] for i in range(n)])
    assert np.abs(a - b).max() < 0.02
    return ref


def run_across_two_routers(tmp_path, relay: bool, secure: bool = False) -> None:
    """The NEAR_GRID3 comparison over two meshed routers (``swarm run --routers 2``), with
    what such a run must show: both routers, a relay per router if ``relay``, the second
    meshed with the first (over TLS when ``secure``), every robot hearing all the others."""
    from swarm_emulator.experiments import config
    from swarm_emulator.experiments.run import runner  # the helpers of unit tests need none

    cfg = config.load(None, NEAR_GRID3_SCENARIO)
    emu = runner.run(cfg, tmp_path / "emu", routers=2, relay=relay, secure=secure)
    matches_simulation(emu, cfg, tmp_path / "sim")
    # two routers, the second linked to the first; robots on both used robots on the other
    procs = json.loads((tmp_path / "emu" / "pids.json").read_text())
    assert [name for name in procs if name.startswith("router")] == ["router", "router 1"]
    assert [name for name in procs if name.startswith("relay")] == (["relay 0", "relay 1"] if relay else [])
    assert emu["delivered"] > 0 and emu["malformed"] == 0 and emu["delay_mean_ms"] > 0
    # the first router's line names the endpoint the second dials: its tls/ one when secured
    heard = (tmp_path / "emu" / "logs" / "router.log").read_text().split("listening on ")[1].split(" ")
    first = heard[2] if secure else heard[0]
    assert first.startswith("tls/" if secure else "tcp/")
    assert f"meshed with {first}" in (tmp_path / "emu" / "logs" / "router-1.log").read_text()
    rows = csvrows(tmp_path / "emu" / "trajectories.csv")
    final = {int(r["id"]): set(map(int, r["neighbors"].split())) for r in rows if r["t"] == rows[-1]["t"]}
    # robot i is a client of router i % 2; on the full topology it hears all 8 others (through
    # its router's relay: relay k decides for the robots of router k, hearing every robot)
    assert all(final[i] == set(range(9)) - {i} for i in range(9))


def swarm_cli(*args: str) -> list[str]:
    """The argv of a ``swarm`` command in this interpreter (PATH need not hold the script)."""
    return [sys.executable, "-m", "swarm_emulator.experiments.cli", *args]


def binomial_interval(n: int, p: float, confidence: float) -> tuple[int, int]:
    """The central interval [lo, hi] of Binomial(n, p) holding at least ``confidence`` of its
    mass (at most (1 - confidence) / 2 outside on either side), computed exactly, so it is
    right for any n, not only where the normal approximation is."""
    import math

    tail = (1.0 - confidence) / 2
    if n == 0:
        return 0, 0
    logs = [math.lgamma(n + 1) - math.lgamma(k + 1) - math.lgamma(n - k + 1)
            + k * math.log(p) + (n - k) * math.log1p(-p) for k in range(n + 1)]
    pmf = np.exp(np.array(logs))
    below = np.concatenate([[0.0], np.cumsum(pmf)[:-1]])  # P(X < k)
    above = np.concatenate([np.cumsum(pmf[::-1])[::-1][1:], [0.0]])  # P(X > k)
    lo = int(np.flatnonzero(below <= tail).max())
    hi = int(np.flatnonzero(above <= tail).min())
    return lo, hi


def wait_for(predicate, timeout, what):
    """Poll ``predicate`` every 20 ms until it holds; fail naming ``what`` after ``timeout`` s.
    For what the ``swarm`` fixture's waits do not see: processes started by hand, a test's own
    zenoh client."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.02)


def wait_listening(z, keys, n_robots: int, timeout: float = 60) -> None:
    """Wait, as zenoh client ``z`` of a run with key space ``keys``, until its ``n_robots``
    robots and its supervisor hold their liveliness tokens: they are listening, so what ``z``
    puts now reaches them all."""
    import zenoh  # the helpers of unit tests need none

    from swarm_emulator.netmodel import session

    live = z.liveliness().declare_subscriber(keys.robot_alive_all, zenoh.handlers.FifoChannel(64), history=True)
    sup = z.liveliness().declare_subscriber(keys.supervisor_alive, zenoh.handlers.FifoChannel(8), history=True)
    up = set()
    wait_for(lambda: up.update(session.key_id(x.key_expr) for x in iter(live.try_recv, None))
             or len(up) == n_robots, timeout, f"{n_robots} robots alive")
    wait_for(lambda: sup.try_recv() is not None, timeout, "the supervisor alive")
    sup.undeclare()
    live.undeclare()


def spawn(*args, **kw):
    """A CLI process in its own session, as the runner starts them (so stop_all can end its group)."""
    return subprocess.Popen(swarm_cli(*args), start_new_session=True, **kw)


# A tolerance no run reaches: a few robots converge within seconds, and a test that breaks a
# run part-way must find it still going however slow the machine.
NEVER_CONVERGES = "run.tolerance=1e-12"


def run_started(run_dir, rows=2):
    """The supervisor of a run started by hand or through the CLI (a run of the ``swarm``
    fixture has ``wait_samples``) has started the robots and sampled more than ``rows`` times."""
    metrics = run_dir / "metrics.csv"
    return lambda: metrics.exists() and len(metrics.read_text().splitlines()) > rows + 1


def story(events):
    """A run's events without the fidelity reports (``overloaded``, ``recovered``), which a
    busy test machine may add to any run: what the tests that list a run's events expect."""
    return [e for e in events if e["event"] not in ("overloaded", "recovered")]


def csvrows(path):
    """The rows of a CSV file as dicts."""
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def refused_by_reason(summary: dict) -> dict[str, dict[str, int]]:
    """summary.json's ``refused``, the reasons that counted something only."""
    return {kind: {r: n for r, n in counts.items() if n} for kind, counts in summary["refused"].items()}


def login(endpoint, secret_dir, user):
    """A zenoh client of ``endpoint`` logged in as ``user`` with its .cred file of ``secret_dir``."""
    import zenoh  # the helpers of unit tests need none

    from swarm_emulator.netmodel import security, session

    cred = security.read_credentials(security.cred_path(secret_dir, user))
    return zenoh.open(session.config("client", connect=[endpoint], connect_timeout_s=10, auth=cred))


def drain(sub) -> list[tuple[str, bytes]]:
    """What subscriber ``sub`` (a FIFO channel) holds now: (key, payload) pairs."""
    return [(str(s.key_expr), s.payload.to_bytes()) for s in iter(sub.try_recv, None)]


def until(sub, want, put, timeout=20.0):
    """Call ``put`` until a sample with payload ``want`` arrives on ``sub`` (a new client
    learns of the router's subscribers shortly after it opens); returns what arrived."""
    got, deadline = [], time.monotonic() + timeout
    while not any(payload == want for _, payload in got):
        assert time.monotonic() < deadline, f"timed out waiting for {want!r}; got {got}"
        put()
        end = time.monotonic() + 0.2
        while time.monotonic() < end and not any(p == want for _, p in got):
            got += drain(sub)
            time.sleep(0.005)
    return got
