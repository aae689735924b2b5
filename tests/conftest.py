"""Hypothesis runs the same examples on every machine by default, so a CI run is repeatable;
``pytest --hypothesis-profile=explore`` searches with fresh random examples (and more of them).

``no_process_left_behind``, which the files that start real processes use on every test, comes
from the package's own pytest plugin (``swarm_emulator.experiments.pytest_plugin``), as do the
``zenoh_router`` and ``swarm`` fixtures."""

from hypothesis import settings

settings.register_profile("default", derandomize=True)
settings.register_profile("explore", derandomize=False, max_examples=300)
settings.load_profile("default")
