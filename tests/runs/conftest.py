"""Tiny run configs for the main job's tests (fast backends, a small easy forest)."""

from __future__ import annotations

from pathlib import Path

import pytest

TINY_TOML = """
preset = "demo"
[env]
size = [12, 12, 5]
n_agents = 2
max_cycles = 20
[env.options]
n_dynamic_obstacles = 1
n_target_zones = 1
n_nofly_zones = 1
n_hot_spots = 1
tree_density = 0.03
[quantum]
backend = "{quantum}"
shots = 100
replan_every = 5
[neuro]
backend = "{neuro}"
n_hidden = 32
steps_per_decision = 10
target_update_every = 20
demo_episodes = 1
pretrain_updates = 10
[train]
episodes = {episodes}
batch_size = 16
eval_every = 2
eval_episodes = 1
"""


def write_tiny(
    path: Path, *, quantum: str = "aer-statevector", neuro: str = "torch-lif", episodes: int = 3
) -> Path:
    """Write a tiny run config and return its path."""
    path.write_text(TINY_TOML.format(quantum=quantum, neuro=neuro, episodes=episodes))
    return path


@pytest.fixture
def tiny_config(tmp_path):
    """Factory for tiny run-config files."""

    def make(**kw):
        return write_tiny(tmp_path / f"tiny-{len(list(tmp_path.glob('tiny-*')))}.toml", **kw)

    return make
