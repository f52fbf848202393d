"""Runs: the run configuration, the run directory and its checkpoints, train / evaluate / resume."""
