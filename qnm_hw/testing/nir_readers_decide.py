"""Run a NIR file in one outside reader, with that reader's own import, and write its decisions.

Runs in the reader's own environment (``make nir-readers``), called by
:func:`qnm_hw.testing.nir_readers.reader_decisions`; it never imports qnm-hw::

    DIR/READER/bin/python qnm_hw/testing/nir_readers_decide.py READER NETWORK.nir OBS.npy OUT.npy

``OBS.npy``: float32 ``[n, n_in]`` network inputs (observations and plan features). How to run
the graph is what its metadata says to a user (``steps``, ``dt``, ``dynamics``): each input is
held for ``steps`` steps and the decision is the argmax of the ``Output`` values summed over
the window. ``OUT.npy``: int64 ``[n]`` decisions.
"""

from __future__ import annotations

import logging
import sys
import warnings

import nir
import numpy as np
import torch


def _meta(graph) -> dict:
    out = {}
    for k, v in graph.metadata.items():
        v = v.decode() if isinstance(v, bytes) else v
        out[k] = v.item() if hasattr(v, "item") else v
    return out


def norse(graph, x: torch.Tensor, steps: int, meta: dict) -> torch.Tensor:
    """norse.torch.from_nir, stepped with its state; reset as the dynamics state it."""
    import norse.torch as nt  # reader's venv only
    from norse.torch.functional.reset import reset_subtract, reset_value  # reader's venv only

    reset = reset_subtract if meta["dynamics"] == "nir-portable" else reset_value
    net = nt.from_nir(graph, dt=float(meta["dt"]), reset_method=reset)
    state, total = None, 0.0
    for _ in range(steps):
        out, state = net(x, state)
        total = total + out
    return total


def snntorch(graph, x: torch.Tensor, steps: int, meta: dict) -> torch.Tensor:
    """snntorch.import_nir.import_from_nir (hidden states inside the modules: reset first)."""
    from snntorch import utils  # reader's venv only
    from snntorch.import_nir import import_from_nir  # reader's venv only

    net = import_from_nir(graph)
    utils.reset(net)
    state, total = None, 0.0
    for _ in range(steps):
        out, state = net(x, state)
        total = total + out
    return total


def rockpool(graph, x: torch.Tensor, steps: int, meta: dict) -> torch.Tensor:
    """rockpool.nn.modules.torch.nir.from_nir on the whole window, [batch, steps, inputs]."""
    from rockpool.nn.modules.torch.nir import from_nir  # reader's venv only

    out, _ = from_nir(graph)(x[:, None, :].repeat(1, steps, 1))
    return out.sum(1)


def sinabs(graph, x: torch.Tensor, steps: int, meta: dict) -> torch.Tensor:
    """sinabs.nir.from_nir on the whole window, [batch * steps, inputs] (Squeeze layers)."""
    from sinabs.nir import from_nir  # reader's venv only

    n = x.shape[0]
    out = from_nir(graph, batch_size=n)(x[:, None, :].repeat(1, steps, 1).reshape(n * steps, -1))
    out = out[0] if isinstance(out, tuple) else out
    return out.reshape(n, steps, -1).sum(1)


READERS = {"norse": norse, "snntorch": snntorch, "rockpool": rockpool, "sinabs": sinabs}


def main(reader: str, network: str, obs: str, out: str) -> None:
    """Read ``network`` with ``reader``'s import, decide on ``obs``, save the decisions."""
    warnings.simplefilter("ignore")
    logging.disable(logging.WARNING)
    graph = nir.read(network)
    meta = _meta(graph)
    x = torch.from_numpy(np.load(obs).astype(np.float32))
    with torch.no_grad():
        total = READERS[reader](graph, x, int(meta["steps"]), meta)
    decisions = torch.argmax(total, dim=1).numpy().astype(np.int64)
    np.save(out, decisions)
    print(f"{reader}: {len(decisions)} decisions, Output width {total.shape[1]}")


if __name__ == "__main__":
    main(*sys.argv[1:5])
