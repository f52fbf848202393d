"""Fixtures of the comparison tests: the tiny easy environment as a config table."""

from __future__ import annotations

from typing import Any

import pytest

from qnm_hw.env.config import TINY_KWARGS


@pytest.fixture
def tiny():
    """Config table of ``TINY_KWARGS`` with a short schedule (1 evaluation episode)."""
    kw = dict(TINY_KWARGS)
    size, n, cycles = kw.pop("size"), kw.pop("n_agents"), kw.pop("max_cycles")
    data: dict[str, Any] = {
        "env": {"size": list(size), "n_agents": n, "max_cycles": cycles, "options": kw},
        "train": {"eval_every": 2, "eval_episodes": 1},
    }
    return data
