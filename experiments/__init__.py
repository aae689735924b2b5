"""Configuration, the reference simulator, the runner and the ``swarm`` command line."""
