"""Fixtures of the mitigation tests: the real noisy and exact backends (built once)."""

from __future__ import annotations

import pytest
import torch

from qnm_hw.hardware.quantum import load_backend


@pytest.fixture(autouse=True)
def _one_torch_thread():
    torch.set_num_threads(1)


# Not shared with tests/quantum: each suite gets its own backends and so its own seed stream,
# which keeps the statistical ZNE/readout tests independent of what ran before them.
@pytest.fixture(scope="session")
def sv_backend():
    return load_backend("aer-statevector")


@pytest.fixture(scope="session")
def noisy_backend():
    return load_backend("aer-noisy")
