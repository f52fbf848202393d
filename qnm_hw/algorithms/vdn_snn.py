"""VDN+SNN: VDN whose agent networks are the spiking Q-network, without a quantum layer.

Q_tot = sum_i Q_i(o_i, a_i) as in :mod:`~qnm_hw.algorithms.vdn`; each Q_i is read out of the
spike counts of :class:`~qnm_hw.agent.learner.SpikingQNetwork` (input - 128 LIF - 9 LIF,
the hybrid's network and window, ``[neuro]`` settings) over one decision window, and trained
through the window by backpropagation with the fast-sigmoid surrogate gradient. The loss adds
the paper's spike-energy term, exactly as the hybrid's spiking DQN does::

    L = TD(Q_tot) + beta * mean_b spikes_b / (N_neurons * steps)      beta = [neuro] 0.05

Input: the observation with the agent's one-hot id appended (parameter sharing, as VDN).
No plan features, no fusion, no safety layers: the inhibitory guard is off by default
(``[baselines.vdn_snn] guard``). Execution runs the same step code as the ``torch-lif``
backend (:func:`~qnm_hw.hardware.neuromorphic.dynamics.run_window`) with hard spikes.

Hyperparameters (``[baselines.vdn_snn]``): Adam lr 0.001 (the paper's spiking Q-learning),
target copy every 200 updates, gradient clip 10; gamma, batch, epsilon from ``[train]``.
Energy per decision: the Loihi model of :mod:`qnm_hw.hardware.neuromorphic.energy` from the window's
actual spike counts (the hybrid's spiking network reports the same model).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import torch

from qnm_hw.agent.guard import guard_for
from qnm_hw.agent.learner import SpikingQNetwork
from qnm_hw.algorithms.vdn import VDN
from qnm_hw.hardware.neuromorphic.backend import make_decision
from qnm_hw.hardware.neuromorphic.energy import energy_per_decision
from qnm_hw.hardware.neuromorphic.spec import NetworkSpec


class VDNSNN(VDN):
    """VDN with spiking agent networks."""

    name = "vdn-snn"
    # It trains and acts on its own torch spiking network, but its run config still names a
    # neuromorphic profile, which is checked like the hybrid's so a bad --neuro is not ignored.
    backend_kinds = ("neuromorphic",)

    def __init__(self, config: Any, spec: Any) -> None:
        self._windows: dict[bool, Any] = {}  # last window of a training / a no-grad pass
        super().__init__(config, spec)

    def hyperparams(self) -> Any:
        """``[baselines.vdn_snn]``."""
        return self.config.baselines.vdn_snn

    def make_agent(self) -> torch.nn.Module:
        """The spiking Q-network (random init as the hybrid's, guard per config)."""
        nc = self.config.neuro
        seed = int(self.rng.integers(0, 2**31))
        spec = NetworkSpec.random(
            self.n_in,
            nc.n_hidden,
            self.spec.n_actions,
            seed=seed,
            guard=guard_for(self.n_in, self.spec.n_actions, self.hp.guard),
            steps=nc.steps_per_decision,
        )
        return SpikingQNetwork(spec, alpha=nc.surrogate_alpha)

    def make_optimizer(self) -> torch.optim.Optimizer:
        """Adam, as the paper's spiking Q-learning."""
        return torch.optim.Adam(self.params, lr=self.hp.lr)

    def agent_q(self, net: torch.nn.Module, x: torch.Tensor, *, train: bool) -> torch.Tensor:
        """Decoded spike counts; the surrogate gradient flows only in training passes."""
        q, window = net(x, surrogate=train)
        self._windows[train] = window
        return q

    def extra_loss(self) -> torch.Tensor:
        """The spike-energy term of the last training pass (a firing probability, in [0, 1])."""
        r, s = self._windows[True], self.agent.spec
        spikes = r.hidden_counts.sum(1) + r.out_counts.sum(1)
        return (
            self.config.neuro.spike_energy_beta * spikes.mean() / ((s.n_hidden + s.n_out) * s.steps)
        )

    def decision_gauges(self, x: torch.Tensor) -> dict[str, float]:
        """Loihi energy model on the window's spikes, and the output spike entropy."""
        r, spec = self._windows[False], self.agent.spec
        guard = r.guard_counts.sum(1).numpy() if r.guard_counts is not None else np.zeros(self.n)
        dec = make_decision(
            spec, r.out_counts.numpy(), r.hidden_counts.sum(1).numpy(), guard, time.perf_counter()
        )
        return {
            "energy_per_decision_j": float(energy_per_decision(dec, spec, "loihi").mean()),
            "spike_entropy": float(dec.spike_entropy.mean()),
        }
