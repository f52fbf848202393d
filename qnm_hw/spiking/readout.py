"""The population-coded Q readout: the spiking Q-network's, and its dense twin's.

Output units come in groups of ``population``: one group per action and, with the dueling
readout, one more for the state value (:mod:`qnm_hw.hardware.neuromorphic.spec`). A group's
output ``G`` is the sum of its units' outputs (spike counts in the spiking network, linear
activations in the dense twin, :mod:`qnm_hw.algorithms.vdn_dqn`), decoded as::

    plain:    Q_a = s * G_a + offset                               s, offset trained
    dueling:  Q_a = s * (G_a - mean_b G_b) + s_V * G_V + offset    s fixed; s_V, offset trained

with ``s = exp(log_scale)`` and ``s_V = exp(log_value_scale)`` (kept positive). The dueling
readout's advantage scale stays fixed: learned, a per-spike scale grows and the actions' spike
margins shrink (measured in :mod:`qnm_hw.hardware.neuromorphic.spec`). :class:`PopulationReadout`
is the one implementation of both; :meth:`NetworkSpec.decode` is its numpy form for backends.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch


def readout_settings(population: int, dueling: bool, advantage_scale: float) -> dict[str, Any]:
    """The readout of ``[neuro]``'s ``population``, ``dueling`` and ``advantage_scale``.

    Keyword arguments of :meth:`PopulationReadout.init_readout` and of
    :meth:`NetworkSpec.random` (the initial decode: Q per unit of group output is the fixed
    ``advantage_scale`` with the dueling readout, else 1.0, trained from there).
    """
    return {
        "population": int(population),
        "value_group": bool(dueling),
        "decode_scale": advantage_scale if dueling else 1.0,
    }


class PopulationReadout(torch.nn.Module):
    """A Q-network module whose Q-values are the population readout of its output units.

    Subclasses compute their output units and call :meth:`decode`; they call
    :meth:`init_readout` once in ``__init__``, after registering their own weights (the
    registration order is the order of the parameters in an optimiser and its checkpoint).

    Attributes:
        n_actions: Actions (readout groups less the value group).
        population: Output units per group.
        value_group: Dueling readout (a value group after the action groups).
    """

    n_actions: int
    population: int
    value_group: bool

    def init_readout(
        self,
        *,
        n_actions: int,
        population: int,
        value_group: bool,
        decode_scale: float,
        decode_offset: float = 0.0,
        value_scale: float = 1.0,
    ) -> None:
        """Register the decode's parameters ``offset``, ``log_scale``, ``log_value_scale``.

        Trainable: ``offset``, and ``log_value_scale`` (dueling) or ``log_scale`` (plain); the
        dueling readout's ``log_scale`` is a buffer (fixed). The defaults are
        :class:`~qnm_hw.hardware.neuromorphic.spec.NetworkSpec`'s.
        """
        self.n_actions, self.population = int(n_actions), int(population)
        self.value_group = bool(value_group)
        self.offset = _param(decode_offset)
        if self.value_group:
            self.register_buffer("log_scale", _tensor(math.log(decode_scale)))
            self.log_value_scale = _param(math.log(value_scale))
        else:
            self.log_scale = _param(math.log(decode_scale))
        self._plain_value_scale = float(value_scale)

    @property
    def n_units(self) -> int:
        """Output units: ``(n_actions + value group) * population``."""
        return (self.n_actions + int(self.value_group)) * self.population

    def group_counts(self, out_counts: torch.Tensor) -> torch.Tensor:
        """Output per readout group ``[B, groups]`` (actions, then any value group)."""
        return out_counts.reshape(out_counts.shape[0], -1, self.population).sum(dim=2)

    def action_counts(self, out_counts: torch.Tensor) -> torch.Tensor:
        """Output per action ``[B, n_actions]``: each action group's sum."""
        return self.group_counts(out_counts)[:, : self.n_actions]

    def decode(self, out_counts: torch.Tensor) -> torch.Tensor:
        """Q-values ``[B, n_actions]`` of the output units ``[B, n_units]``, differentiable."""
        groups = self.group_counts(out_counts)
        n = self.n_actions
        adv = groups[:, :n]
        if not self.value_group:
            return torch.exp(self.log_scale) * adv + self.offset
        centred = adv - adv.mean(dim=1, keepdim=True)
        value = torch.exp(self.log_value_scale) * groups[:, n]
        return torch.exp(self.log_scale) * centred + value[:, None] + self.offset

    def readout_values(self) -> tuple[float, float, float]:
        """``(decode_scale, decode_offset, value_scale)`` now (a NetworkSpec's decode fields)."""
        scale = float(torch.exp(self.log_scale.detach()))
        if not self.value_group:
            return scale, float(self.offset.detach()), self._plain_value_scale
        return scale, float(self.offset.detach()), float(torch.exp(self.log_value_scale.detach()))


def _tensor(a: Any) -> torch.Tensor:
    return torch.as_tensor(np.array(a), dtype=torch.float32)


def _param(a: Any) -> torch.nn.Parameter:
    return torch.nn.Parameter(_tensor(a))
