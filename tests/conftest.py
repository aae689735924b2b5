"""Hypothesis runs the same examples on every machine by default, so a CI run is repeatable;
``pytest --hypothesis-profile=explore`` searches with fresh random examples (and more of them).

``no_process_left_behind``: the files that start real processes use it on every test."""

import psutil
import pytest
from hypothesis import settings

settings.register_profile("default", derandomize=True)
settings.register_profile("explore", derandomize=False, max_examples=300)
settings.load_profile("default")


@pytest.fixture
def no_process_left_behind():
    """Fails the test if a process it started (a router, a supervisor, a robot) outlives it."""
    me = psutil.Process()
    before = {p.pid for p in me.children(recursive=True)}
    yield
    left = [p for p in me.children(recursive=True) if p.pid not in before]
    gone, alive = psutil.wait_procs(left, timeout=10)
    for p in alive:
        p.kill()
    assert not alive, f"processes left behind: {[(p.pid, p.cmdline()) for p in alive]}"
