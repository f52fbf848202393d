"""``nengo-cpu``: the Nengo reference simulator, every agent in one network built once.

The agents are stacked (:func:`~qnm_hw.hardware.neuromorphic.nengo_net.build_agents`): each
population is one ensemble holding every agent, its weights block-diagonal, so a time step is 21
operators for 10 agents instead of 141 (the decision 2-3x faster, the same spike counts).
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
import scipy.sparse
from nengo.builder import Model
from nengo.builder.neurons import SimNeurons
from nengo.builder.processes import SimProcess
from nengo.cache import NoDecoderCache

from qnm_hw.hardware.neuromorphic.backend import NeuromorphicBackend, NeuromorphicOptions, Runner
from qnm_hw.hardware.neuromorphic.nengo_net import (
    build_agents,
    has_constants,
    nengo,
    quiet_build,
    transforms,
)
from qnm_hw.hardware.neuromorphic.spec import NetworkSpec


def _writable(arr: np.ndarray) -> np.ndarray:
    """A writable view of the memory behind a signal Nengo exposes read-only.

    Nengo marks weight and bias signals read-only (they never change during a run); writing
    them between runs is safe because the operators read the same memory.
    """
    root = arr
    while root.base is not None and isinstance(root.base, np.ndarray):
        root = root.base
    if not root.flags.writeable:
        root.setflags(write=True)
    offset = arr.__array_interface__["data"][0] - root.__array_interface__["data"][0]
    return np.ndarray(arr.shape, arr.dtype, buffer=root, offset=offset, strides=arr.strides)


def state_arrays(sim: nengo.Simulator) -> list[np.ndarray]:
    """The arrays holding a simulator's dynamic state: neuron and synapse states and outputs."""
    seen, arrays = set(), []
    for op in sim._step_order:
        if isinstance(op, SimNeurons | SimProcess):
            sigs = list(op.state.values()) if isinstance(op.state, dict) else []
            sigs += [op.output] if op.output is not None else []
            for sig in sigs:
                arr = sim.signals[sig]
                if id(arr) not in seen:
                    seen.add(id(arr))
                    arrays.append(arr)
    return arrays


class NengoRunner(Runner):
    """One ``nengo.Simulator`` for all agents, reset to rest before each decision.

    Reset is done by zeroing the state signals of the neuron and synapse operators (voltages,
    refractory timers, filter states and outputs), not ``Simulator.reset()``, which would also
    restore the weights to their build-time values. Weight updates write the connection weight
    and ensemble bias signals in place: no rebuild.
    """

    def __init__(
        self, spec: NetworkSpec, n_agents: int, backend: str, seed: int, *, stacked: bool = True
    ):
        """Build the network (``stacked``: one ensemble per population; else one per agent)."""
        super().__init__(spec, n_agents, backend)
        self._x = np.zeros(n_agents * spec.n_in)
        with nengo.Network(seed=seed) as net:
            inp = nengo.Node(lambda t: self._x, size_out=self._x.size, label="inputs")
            one = nengo.Node(1.0, label="one") if has_constants(spec) else None
            self._groups = build_agents(spec, n_agents, inp, one, stacked=stacked)
            probe = lambda e: None if e is None else nengo.Probe(e.neurons)  # noqa: E731
            self._probes = [
                (probe(g.output), probe(g.hidden), probe(g.guard)) for g in self._groups
            ]
        self._net = net
        # Every connection is neuron to neuron (no decoders to solve), so no decoder cache:
        # nengo's shared on-disk cache would only add a file lock, which concurrent processes
        # (a sweep's workers) wait on and can time out on.
        model = Model(dt=spec.dt, decoder_cache=NoDecoderCache())
        self.sim = quiet_build(
            lambda: nengo.Simulator(net, progress_bar=False, optimize=True, model=model)
        )
        self._state = state_arrays(self.sim)
        self._has_c = one is not None

    def _reset(self) -> None:
        for arr in self._state:
            arr[...] = 0
        self.sim.clear_probes()

    def update_weights(self, spec: NetworkSpec) -> None:
        """Write weights and biases into the built simulator's signals (no rebuild)."""
        super().update_weights(spec)
        tr = transforms(self.spec)
        sig, model = self.sim.signals, self.sim.model
        for g in self._groups:
            for name, conn in g.conns.items():
                held = sig[model.sig[conn]["weights"]]
                if scipy.sparse.issparse(held):  # block-diagonal: its data is the blocks in order
                    # Each block's row written in place, broadcast: no temporary of the whole
                    # fleet's weights (120 MB at 1,000 agents, page-faulted in on every sync).
                    blocks = _writable(held.data).reshape(g.copies, -1)
                    blocks[...] = np.asarray(tr[name]).reshape(1, -1)
                else:  # a dense block (one agent), or the constants' column once per agent
                    _writable(held)[...] = np.tile(tr[name], (g.copies, 1)).reshape(held.shape)
            pops = ((g.hidden, "bias_hidden"), (g.output, "bias_out"), (g.guard, "bias_guard"))
            for ens, key in pops:
                if ens is not None:
                    bias = np.tile(tr[key], g.copies)
                    _writable(sig[model.sig[ens.neurons]["bias"]])[...] = bias

    def _run(self, x: np.ndarray, raster: bool):
        self._reset()
        self._x[:] = x.reshape(-1)
        self.sim.run_steps(self.spec.steps)
        d, n = self.sim.data, self.n_agents

        def spikes(k: int) -> np.ndarray:  # [agents, steps, neurons] of population k
            pairs = zip(self._groups, self._probes, strict=True)
            return np.concatenate([self._spikes(d[p[k]], g.copies) for g, p in pairs])

        counts = spikes(0).sum(1)
        hid = spikes(1)
        guard = spikes(2).sum((1, 2)) if self.spec.guard is not None else np.zeros(n)
        return counts, hid.sum((1, 2)), guard, hid.astype(np.uint8) if raster else None

    def _spikes(self, data: np.ndarray, copies: int) -> np.ndarray:
        """A probe's ``[steps, copies * n]`` output as spikes ``[copies, steps, n]``."""
        return (data > 0).reshape(self.spec.steps, copies, -1).transpose(1, 0, 2)

    def close(self) -> None:
        """Close the simulator."""
        if not self.closed:
            self.sim.close()
        super().close()


class NengoBackend(NeuromorphicBackend):
    """Nengo 3.2's reference simulator on the CPU."""

    Options: ClassVar[type[NeuromorphicOptions]] = NeuromorphicOptions

    def build(self, spec: NetworkSpec, n_agents: int) -> Runner:
        """Build one network of ``n_agents`` agents and its simulator (once)."""
        return NengoRunner(self.prepare(spec, n_agents), n_agents, self.name, self.options.seed)
