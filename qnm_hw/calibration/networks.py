"""What the neuromorphic calibration jobs share: the network's digest, greedy decisions.

Both jobs run a network on recorded inputs, handed in by the caller
(:class:`~qnm_hw.calibration.base.JobContext`): calibration knows nothing of the forest or the
agent; the command line takes the default workload (prior rollouts in ``forest_uav_v0``, the
run config's untrained network) from :mod:`qnm_hw.hybrid.workload`, a port check its own policy
and observations.
"""

from __future__ import annotations

import hashlib
from typing import Any

import numpy as np

from qnm_hw.hardware.neuromorphic.spec import NetworkSpec


def network_digest(spec: NetworkSpec) -> str:
    """SHA-256 of a network's weights and sizes (names what a quantization was fitted on)."""
    h = hashlib.sha256()
    for a in (spec.w_hidden, spec.b_hidden, spec.w_out, spec.b_out):
        h.update(np.ascontiguousarray(a, dtype=np.float32).tobytes())
    h.update(repr((spec.n_in, spec.n_hidden, spec.n_out, spec.n_guard, spec.steps)).encode())
    return h.hexdigest()


def network_summary(spec: NetworkSpec) -> dict[str, Any]:
    """What a job's record says of the network it ran: digest and sizes."""
    return {
        "sha256": network_digest(spec),
        "n_in": spec.n_in,
        "n_hidden": spec.n_hidden,
        "n_out": spec.n_out,
        "n_guard": spec.n_guard,
        "steps": spec.steps,
    }


def greedy(runner, x: np.ndarray) -> tuple[np.ndarray, list]:
    """Greedy actions for every row of ``x`` through a runner of ``runner.n_agents`` agents."""
    n = runner.n_agents
    out = np.empty(len(x), dtype=np.int64)
    decisions = []
    for start in range(0, len(x), n):
        chunk = x[start : start + n]
        pad = np.zeros((n, x.shape[1]), dtype=np.float32)
        pad[: len(chunk)] = chunk
        dec = runner.decide(pad)
        out[start : start + len(chunk)] = dec.actions[: len(chunk)]
        decisions.append(dec)
    return out, decisions
