"""A run spread over two meshed routers (``swarm run --routers 2``), as over two hosts, on loopback,
with every pose its own message or through a relay per router (``--relay``)."""

import json

import numpy as np
import pytest

from swarm_emulator.experiments import config as C
from swarm_emulator.experiments import runner
from swarm_emulator.experiments.sim import simulate
from helpers import GRID3, csvrows

pytestmark = pytest.mark.usefixtures("no_process_left_behind")


def run_across_two_routers(tmp_path, relay: bool, secure: bool = False) -> None:
    """Run the scenario and bound of test_emulator's one-router comparison with the simulator
    on two routers and check it agrees; test_security runs it secured."""
    start = GRID3 + np.random.default_rng(1).uniform(-0.08, 0.08, GRID3.shape)
    cfg = C.load(None, ["swarm.n_robots=9", 'control.law="voronoi"', "control.gain=20",
                        'environment.density="uniform"', f"swarm.initial={start.tolist()}",
                        "run.tolerance=1e-3", "run.duration_s=40"])
    emu = runner.run(cfg, tmp_path / "emu", routers=2, relay=relay, secure=secure)
    (tmp_path / "sim").mkdir()
    ref = simulate(cfg, tmp_path / "sim")
    assert emu["converged"] and ref["converged"] and emu["alive"] == list(range(9))
    a = np.array([emu["final_positions"][str(i)] for i in range(9)])
    b = np.array([ref["final_positions"][str(i)] for i in range(9)])
    assert np.abs(a - b).max() < 0.02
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


@pytest.mark.parametrize("relay", [False, True])
def test_a_run_across_two_routers_matches_the_simulation_as_one_router_does(tmp_path, relay):
    run_across_two_routers(tmp_path, relay)
