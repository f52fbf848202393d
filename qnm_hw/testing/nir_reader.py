"""A NIR reader that follows the NIR spec alone: nirtorch executing NIR's ODEs, no metadata.

For checking that a NIR file means the same to any reader (``tests/hardware/neuromorphic/
test_nir_flavour.py``, ``tests/evaluation/port/test_bundle_nir_readers.py``,
``bench/nir_reader.py``). The reader knows nothing of qnm-hw: it reads the file with
``nir.read``, drops the graph's metadata, and executes it with ``nirtorch.nir_to_torch`` and
modules written from the NIR spec's equations alone (CubaLIF ``tau_syn dI/dt = -I + w_in S``,
``tau_mem dv/dt = v_leak - v + r I``; LIF ``tau dv/dt = v_leak - v + r I``; Affine ``W x + b``),
integrated by forward Euler at 1 ms (every derivative at the previous state, as
``nir-cubalif`` trains), spikes as unit-area events, the input held for ``steps`` steps (20,
the default window), and the decision the argmax of ``Output`` summed over the window. In a
standard-flavour file ``Output`` is the readout node's (each action's population summed, the
value group dropped), so that argmax is the policy's decision; in a ``neurons``-flavour file it
is the most-spiking output neuron, the decision only for ``population = 1``. nirtorch 2.6's
default Affine mapping drops the bias (it assigns ``module.weight.bias``), so the reader maps
Affine itself, as the spec says.
"""

from __future__ import annotations

from pathlib import Path

import nir
import numpy as np
import torch

DT, STEPS = 1e-3, 20


def _t(a) -> torch.Tensor:
    return torch.as_tensor(np.asarray(a), dtype=torch.float64)


class EulerCubaLIF(torch.nn.Module):
    """NIR CubaLIF, forward Euler: v from the previous I, then I from this step's input."""

    def __init__(self, n):
        super().__init__()
        self.p = {k: _t(getattr(n, k)) for k in ("tau_syn", "tau_mem", "r", "v_leak", "w_in")}
        self.p["v_threshold"], self.p["v_reset"] = _t(n.v_threshold), _t(n.v_reset)

    def forward(self, x, state=None):
        """One step: ``(spikes / dt, (v, I))``."""
        p = self.p
        v, i = (torch.zeros_like(x), torch.zeros_like(x)) if state is None else state
        v = v + DT / p["tau_mem"] * (p["v_leak"] - v + p["r"] * i)
        i = i + DT / p["tau_syn"] * (-i + p["w_in"] * x)
        z = (v > p["v_threshold"]).to(x.dtype)
        v = torch.where(z > 0, p["v_reset"].expand_as(v), v)
        return z / DT, (v, i)


class EulerLIF(torch.nn.Module):
    """NIR LIF, forward Euler."""

    def __init__(self, n):
        super().__init__()
        self.p = {k: _t(getattr(n, k)) for k in ("tau", "r", "v_leak", "v_threshold", "v_reset")}

    def forward(self, x, state=None):
        """One step: ``(spikes / dt, v)``."""
        p = self.p
        v = torch.zeros_like(x) if state is None else state
        v = v + DT / p["tau"] * (p["v_leak"] - v + p["r"] * x)
        z = (v > p["v_threshold"]).to(x.dtype)
        return z / DT, torch.where(z > 0, p["v_reset"].expand_as(v), v)


def _affine(n):
    lin = torch.nn.Linear(n.weight.shape[1], n.weight.shape[0], bias=True)
    lin.weight.data, lin.bias.data = _t(n.weight).float(), _t(n.bias).float()
    return lin


def nirtorch_decisions(path: str | Path, x: np.ndarray, steps: int = STEPS) -> np.ndarray:
    """Decisions of the graph at ``path`` read by nirtorch, without any of our metadata.

    ``steps``: the window (the one number of the run a user takes from the file's metadata).
    """
    # nirtorch is a test/dev dependency (the ``dev`` extra), imported only by this checker.
    import nirtorch

    graph = nir.read(str(path))
    graph.metadata = {}
    node_map = {nir.CubaLIF: EulerCubaLIF, nir.LIF: EulerLIF, nir.Affine: _affine}
    module = nirtorch.nir_to_torch(graph, node_map, dtype=torch.float64)
    xt, state, counts = _t(x), None, 0
    with torch.no_grad():
        for _ in range(steps):
            out, state = module(xt, state) if state is not None else module(xt)
            counts = counts + out * DT
    return torch.argmax(counts, dim=1).numpy()
