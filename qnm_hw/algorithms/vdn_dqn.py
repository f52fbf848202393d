"""VDN+DQN: VDN+SNN with a dense agent network, so "SNN vs DQN" is compared like for like.

:mod:`~qnm_hw.algorithms.vdn_snn` with one piece changed: each Q_i is read out of a dense
network instead of the spiking Q-network's spike counts (issue 34, item 4).

Identical to VDN+SNN:

* the inputs: the observation with the agent's one-hot id appended (``agent_inputs``,
  parameter sharing);
* the hidden width, ``[neuro] n_hidden`` (128 at the presets);
* the readout: :class:`~qnm_hw.spiking.readout.PopulationReadout`, the spiking network's own
  (``[neuro] population`` output units per action, each group summed, the dueling value group
  when ``[neuro] dueling``, the same decode with the advantage scale fixed at
  ``[neuro] advantage_scale`` and the value scale and offset trained, from the same initial
  values), so both rows decode the same number of readout units into Q the same way;
* the learner: VDN's sum of Q_i, its TD target, replay and epsilon-greedy exploration, with
  ``[algorithms.vdn-dqn]`` holding VDN+SNN's training settings and defaults
  (:class:`~qnm_hw.algorithms.vdn_snn.TwinTrainingConfig`: Adam lr 0.001, target copy every
  200 updates, gradient clip 10, no double-Q, epsilon over the run, replay 50,000 joint
  steps); gamma, batch size and the episode budget from ``[train]``;
* the random streams: the network's seed is drawn from the learner's generator exactly as
  VDN+SNN draws its network's, so at a given seed both rows explore and sample their replay
  from the same stream.

Different, each because the dense network has no spikes:

* the network: ``Linear(n_in, n_hidden) - ReLU - Linear(n_hidden, units)``, its output units
  linear (signed activations where the spiking network has spike counts), initialised as
  torch's ``Linear`` (VDN's MLP's initialisation) rather than :meth:`NetworkSpec.random`,
  which sizes LIF gains and biases for firing rates; trained by plain backpropagation instead
  of the surrogate gradient through a decision window;
* the loss is the TD loss alone: no spike-energy term (there are no spikes to count);
* no neuromorphic backend (``backend_kinds = ()``): it acts on its torch network, as VDN does;
  so the robustness evaluation's neuromorphic perturbations do not apply to it;
* no ``guard`` setting: the guard is an inhibitory LIF population acting on spiking output
  neurons (and off in VDN+SNN by default, as in the paper);
* energy per decision: the dense-network model of :mod:`qnm_hw.hardware.neuromorphic.energy`
  (its MACs at 45 nm, the gauge VDN, QMIX and MAPPO report), where VDN+SNN reports the Loihi
  model of its spike counts; no spike entropy.

It is a :class:`~qnm_hw.algorithms.base.DifferentiablePolicy` (VDN's ``action_scores``):
the attack reaches its Q-values through autograd, VDN+SNN's through the surrogate gradient.
"""

from __future__ import annotations

from typing import Any, cast

import torch

from qnm_hw.algorithms.networks import seeded_torch
from qnm_hw.algorithms.vdn import VDN, stacked_linear
from qnm_hw.algorithms.vdn_snn import TwinTrainingConfig
from qnm_hw.spiking.readout import PopulationReadout, readout_settings


class VDNDQNConfig(TwinTrainingConfig):
    """``[algorithms.vdn-dqn]``: VDN+SNN's training settings and defaults (``guard`` aside).

    The network's shape and readout come from ``[neuro]`` (``n_hidden``, ``population``,
    ``dueling``, ``advantage_scale``), as VDN+SNN's do.
    """


class DenseQNetwork(PopulationReadout):
    """``n_in -> n_hidden`` ReLU ``-> units`` linear, decoded by the population readout.

    Args:
        n_in: Input width.
        n_hidden: Hidden units.
        n_actions: Actions.
        readout: :func:`~qnm_hw.spiking.readout.readout_settings` (population, value group,
            decode scale).
    """

    def __init__(self, n_in: int, n_hidden: int, n_actions: int, readout: dict[str, Any]) -> None:
        super().__init__()
        groups = n_actions + int(readout["value_group"])
        self.hidden = torch.nn.Linear(n_in, n_hidden)
        self.out = torch.nn.Linear(n_hidden, groups * int(readout["population"]))
        self.init_readout(n_actions=n_actions, **readout)

    def units(self, x: torch.Tensor) -> torch.Tensor:
        """The output units' activations ``[B, units]`` (what the readout groups and sums)."""
        return self.out(torch.relu(self.hidden(x)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Q-values ``[B, n_actions]`` of inputs ``[B, n_in]``."""
        return self.decode(self.units(x))


class VDNDQN(VDN):
    """VDN+SNN's learner with a dense agent network of the same width and readout."""

    name = "vdn-dqn"
    Config = VDNDQNConfig

    def make_agent(self) -> torch.nn.Module:
        """The dense twin of VDN+SNN's network (``[neuro]``: n_hidden, population, dueling).

        Seeded by a draw from the learner's generator, the draw VDN+SNN makes for its network.
        """
        nc = self.config.neuro
        seed = int(self.rng.integers(0, 2**31))
        readout = readout_settings(nc.population, nc.dueling, nc.advantage_scale)
        with seeded_torch(seed):
            return DenseQNetwork(self.n_in, nc.n_hidden, self.spec.n_actions, readout)

    @classmethod
    def stacked_agent_q(
        cls,
        algos: list[VDN],
        nets: list[torch.nn.Module],
        xs: list[torch.Tensor],
        *,
        train: bool,
    ) -> list[torch.Tensor]:
        """Every seed's dense network at once (batched matmuls), each decoded by its readout."""
        dense = [cast(DenseQNetwork, n) for n in nets]
        h = torch.relu(stacked_linear([n.hidden for n in dense], torch.stack(xs)))
        units = stacked_linear([n.out for n in dense], h)
        return [n.decode(u) for n, u in zip(dense, units.unbind(0), strict=True)]

    def make_optimizer(self) -> torch.optim.Optimizer:
        """Adam, as VDN+SNN."""
        return torch.optim.Adam(self.params, lr=self.hp.lr)
