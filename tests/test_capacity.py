"""The estimate swarm run makes before starting: whether this machine can carry the swarm."""

from swarm_emulator.experiments import config
from swarm_emulator.experiments.run import capacity


def scenario(*overrides):
    return config.load(None, ['control.law="voronoi"', 'environment.density="uniform"', *overrides])


def test_this_machines_speed_is_measured():
    assert capacity.estimate(scenario(), relay=False).speed > 0


def test_the_default_swarm_fits_and_a_large_one_does_not(monkeypatch):
    # on the reference machine: this one's speed, measured in 40 ms, swings with its load (the
    # other tests' processes), and 5x slower the default swarm did not fit
    monkeypatch.setattr(capacity, "reference_step_us", lambda budget_s=0.04: capacity.REFERENCE_STEP_US)
    small = capacity.estimate(scenario(), relay=False)
    assert small.fits and 0 < small.cores_needed and small.speed == 1.0
    # 200 relayed robots on the full topology take in 199 poses a tick each: more than the
    # robots' share of two cores on any machine of this kind
    large = capacity.estimate(scenario("swarm.n_robots=200"), relay=True)
    assert not large.fits and large.cores_needed > capacity.ROBOT_SHARE * 2
    assert capacity.warning(scenario(), relay=False) is None
    line = capacity.warning(scenario("swarm.n_robots=200"), relay=True)
    assert line.startswith("200 robots at 10 Hz ask about ") and "expect a degraded run" in line
    assert "hosts" in line and "swarm sim" in line and "\n" not in line


def test_neighbours_follow_the_topology():
    assert capacity.neighbours(scenario("swarm.n_robots=100")) == 99
    assert capacity.neighbours(scenario("swarm.n_robots=100", "network.range=0.3")) == 28
    assert capacity.neighbours(scenario("swarm.n_robots=100", 'network.topology="knn"', "network.k=4")) == 4
    assert capacity.neighbours(scenario("swarm.n_robots=3", 'network.topology="graph"',
                                        "network.edges=[[0, 1], [1, 2]]")) == 2
