"""QMIX: monotonic value factorisation (Rashid et al. 2018), PyMARL style.

Q_tot(s, a) = f_s(Q_1(o_1, a_1), ..., Q_n(o_n, a_n)), where the mixing network f_s has its
weights produced by hypernetworks that read the global state ``state()``::

    h     = ELU(Q^T |W1(s)| + b1(s))        W1: state -> n x embed   (2-layer hypernetwork)
    Q_tot = h^T |W2(s)| + V(s)              W2: state -> embed x 1   (2-layer hypernetwork)
                                            V:  state -> 1           (2-layer, ReLU)

The absolute value keeps every mixing weight non-negative, so dQ_tot / dQ_i >= 0: the argmax of
Q_tot is the tuple of the agents' own argmaxes and decentralised greedy execution is consistent
with the centralised value (the biases may be any sign; they do not depend on Q).

Everything else is :class:`~qnm_hw.algorithms.vdn.VDN` (agent network, replay, double-Q TD
target, RMSprop, target copies, epsilon-greedy): PyMARL runs QMIX and VDN with the same
learner and only swaps the mixer. Hyperparameters (``[algorithms.qmix]``, PyMARL ``qmix.yaml``):
mixing embed 32, hypernetwork embed 64 (``hypernet_layers: 2``), RMSprop lr 5e-4, alpha 0.99,
eps 1e-5, grad clip 10, double-Q; see :mod:`~qnm_hw.algorithms.vdn` for the shared ones.
"""

from __future__ import annotations

import torch

from qnm_hw.algorithms.vdn import VDN, VDNConfig
from qnm_hw.core.config import PosInt


class QMixer(torch.nn.Module):
    """The monotonic mixing network with state-conditioned hypernetworks.

    Args:
        n_agents: Agents (inputs of the mixer).
        state_dim: Width of the global state.
        embed: Mixing hidden width.
        hypernet_embed: Hidden width of the weight hypernetworks.
    """

    def __init__(self, n_agents: int, state_dim: int, embed: int = 32, hypernet_embed: int = 64):
        super().__init__()
        self.n_agents, self.embed = n_agents, embed
        lin = torch.nn.Linear
        self.hyper_w1 = torch.nn.Sequential(
            lin(state_dim, hypernet_embed), torch.nn.ReLU(), lin(hypernet_embed, embed * n_agents)
        )
        self.hyper_b1 = lin(state_dim, embed)
        self.hyper_w2 = torch.nn.Sequential(
            lin(state_dim, hypernet_embed), torch.nn.ReLU(), lin(hypernet_embed, embed)
        )
        self.hyper_v = torch.nn.Sequential(lin(state_dim, embed), torch.nn.ReLU(), lin(embed, 1))

    def forward(self, qs: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """``Q_tot [B]`` from the agents' chosen Q-values ``[B, n]`` and the states ``[B, S]``."""
        b = qs.shape[0]
        w1 = torch.abs(self.hyper_w1(state)).view(b, self.n_agents, self.embed)
        b1 = self.hyper_b1(state).view(b, 1, self.embed)
        hidden = torch.nn.functional.elu(torch.bmm(qs.view(b, 1, self.n_agents), w1) + b1)
        w2 = torch.abs(self.hyper_w2(state)).view(b, self.embed, 1)
        v = self.hyper_v(state).view(b, 1, 1)
        return (torch.bmm(hidden, w2) + v).view(b)


class QMIXConfig(VDNConfig):
    """``[algorithms.qmix]``: VDN's settings plus the mixing network's (PyMARL ``qmix.yaml``).

    Attributes:
        mixing_embed_dim: Mixing-network width (PyMARL 32).
        hypernet_embed: Hypernetwork hidden width (PyMARL 64).
    """

    mixing_embed_dim: PosInt = 32
    hypernet_embed: PosInt = 64


class QMIX(VDN):
    """VDN's learner with the monotonic mixing network in place of the sum."""

    name = "qmix"
    Config = QMIXConfig

    def make_mixer(self) -> torch.nn.Module:
        """The hypernetwork mixer conditioned on ``state()``."""
        return QMixer(
            self.spec.n_agents,
            self.spec.state_dim,
            self.hp.mixing_embed_dim,
            self.hp.hypernet_embed,
        )
