"""Fixtures of the agent tests: a real exact backend (built once) and observation batches."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from qnm_hw.env.layout import OBS_DIM, OBS_LAYOUT
from qnm_hw.hardware.quantum import load_backend


@pytest.fixture(autouse=True)
def _one_thread():
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


# Not shared with tests/hardware: each suite gets its own backend and so its own seed stream.
@pytest.fixture(scope="session")
def sv_backend():
    return load_backend("aer-statevector")


def random_obs(n: int = 10, seed: int = 0) -> np.ndarray:
    """Plausible observations: proximities in [0, 0.8], a unit target direction."""
    rng = np.random.default_rng(seed)
    obs = rng.uniform(0.0, 0.8, (n, OBS_DIM))
    tgt = rng.normal(size=(n, 3))
    obs[:, OBS_LAYOUT["target_direction"]] = tgt / np.linalg.norm(tgt, axis=1, keepdims=True)
    obs[:, OBS_LAYOUT["velocity"]] = rng.uniform(-1, 1, (n, 3))
    return obs.astype(np.float32)


@pytest.fixture
def make_obs():
    """``make_obs(n, seed)``: a batch of plausible observations."""
    return random_obs
