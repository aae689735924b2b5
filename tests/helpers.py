"""What several test modules share."""

import sys

import numpy as np

# The Voronoi optimum for uniform phi and 9 robots, H_V = 1/108.
GRID3 = np.array([(x, y) for x in (1 / 6, 0.5, 5 / 6) for y in (1 / 6, 0.5, 5 / 6)])


def swarm_cli(*args: str) -> list[str]:
    """The argv of a ``swarm`` command in this interpreter (PATH need not hold the script)."""
    return [sys.executable, "-m", "swarm_emulator.experiments.cli", *args]
