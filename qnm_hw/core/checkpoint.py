"""The checkpoint of a learner: what an algorithm hands the run directory to continue exactly.

Algorithms build it (``Algorithm.checkpoint``) and read it back (``Algorithm.restore``); the run
directory (:mod:`qnm_hw.runs.directory`) writes and verifies it. It lives in core because both
sides need it and the algorithms sit below the runs.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class Checkpoint:
    """Everything needed to continue a run exactly.

    Attributes:
        tensors: Network weights and optimiser tensors (torch), saved as safetensors.
        arrays: Numpy arrays (replay buffer...), saved as npz without pickle.
        state: JSON-able counters, RNG states, multipliers, metric history.
    """

    tensors: dict[str, Any] = field(default_factory=dict)
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    state: dict[str, Any] = field(default_factory=dict)
