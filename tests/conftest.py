"""Hypothesis runs the same examples on every machine by default, so a CI run is repeatable;
``pytest --hypothesis-profile=explore`` searches with fresh random examples (and more of them)."""

from hypothesis import settings

settings.register_profile("default", derandomize=True)
settings.register_profile("explore", derandomize=False, max_examples=300)
settings.load_profile("default")
