"""Fixtures of the baseline tests: one torch thread, and the tiny easy environment as a config."""

from __future__ import annotations

from typing import Any

import pytest
import torch

from qnm_hw.core.config import RunConfig, load_config
from qnm_hw.env.config import TINY_KWARGS


@pytest.fixture(autouse=True)
def _one_thread():
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


def tiny_overrides(**extra: Any) -> dict[str, Any]:
    """Config table of ``TINY_KWARGS`` (12x12x5, 2 agents, 30 steps)."""
    kw = dict(TINY_KWARGS)
    size, n, cycles = kw.pop("size"), kw.pop("n_agents"), kw.pop("max_cycles")
    env = {"size": list(size), "n_agents": n, "max_cycles": cycles, "options": kw}
    return {"env": env, **extra}


@pytest.fixture
def tiny_config():
    """``tiny_config(algo, episodes, seed=0, out=..., **tables) -> RunConfig``."""

    def make(
        algo: str, episodes: int, seed: int = 0, out: str = "runs/test", **tables: Any
    ) -> RunConfig:
        data = tiny_overrides(algo=algo, seed=seed, out=str(out), **tables)
        data.setdefault("train", {}).update(episodes=episodes)
        return load_config("demo", overrides=data)

    return make
