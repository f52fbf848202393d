"""VDN+SNN: VDN whose agent networks are the spiking Q-network, without a quantum layer.

Q_tot = sum_i Q_i(o_i, a_i) as in :mod:`~qnm_hw.algorithms.vdn`; each Q_i is read out of the
spike counts of :class:`~qnm_hw.spiking.learner.SpikingQNetwork` over one decision window: the
hybrid's network, window and readout, from the same ``[neuro]`` settings (input - 128 LIF -
population-coded output, ``population`` = 8 LIF neurons per action, and the dueling readout's
value group, ``dueling``), so VDN+SNN is the hybrid without the quantum layer, as the paper
defines it (issue 33: with one output neuron per action and no dueling, the readout this
project measured at 45-57% tied decisions, it scored below random). Trained through the
window by backpropagation with the fast-sigmoid surrogate gradient. The loss adds
the paper's spike-energy term, exactly as the hybrid's spiking DQN does::

    L = TD(Q_tot) + beta * mean_b spikes_b / (N_neurons * steps)      beta = [neuro] 0.05

Input: the observation with the agent's one-hot id appended (parameter sharing, as VDN).
No plan features, no fusion, no safety layers: the inhibitory guard is off by default
(``[algorithms.vdn-snn] guard``). Training runs the network's torch twin
(:func:`~qnm_hw.hardware.neuromorphic.dynamics.run_window`, surrogate gradients); acting, in
rollouts and evaluation, runs it on the ``--neuro`` backend, as the hybrid does: a runner
built from the current weights and synced after every update (once per episode on a backend
whose weight sync is a rebuild, such as the Loihi emulator).

Hyperparameters (``[algorithms.vdn-snn]``): Adam lr 0.001 (the paper's spiking Q-learning),
target copy every 200 updates, gradient clip 10; gamma, batch, epsilon from ``[train]``.
Energy per decision: the Loihi model of :mod:`qnm_hw.hardware.neuromorphic.energy` from the
backend's actual spike counts (the hybrid's spiking network reports the same model).
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

import numpy as np
import torch
from pydantic import Field

from qnm_hw.algorithms.base import ActResult
from qnm_hw.algorithms.networks import agent_inputs
from qnm_hw.algorithms.vdn import VDN
from qnm_hw.core.config import PosInt, Section
from qnm_hw.core.registry import Backend
from qnm_hw.hardware import neuromorphic
from qnm_hw.hardware.neuromorphic.energy import energy_per_decision
from qnm_hw.hardware.neuromorphic.spec import NetworkSpec
from qnm_hw.spiking.guard import guard_for, safe_speed_threshold
from qnm_hw.spiking.learner import SpikingQNetwork, stacked_forward, stacks
from qnm_hw.spiking.readout import readout_settings


class TwinTrainingConfig(Section):
    """The training settings VDN+SNN and its dense twin share (each in its own table).

    ``[algorithms.vdn-snn]`` and ``[algorithms.vdn-dqn]`` hold these fields with these
    defaults, so the two rows train under the same budget and schedule.

    Attributes:
        lr: Adam learning rate (the paper's spiking Q-learning, 0.001).
        target_update_every: Learner updates between target copies (as ``[neuro]``, 200).
        target_update_unit: ``updates`` (the hybrid's spiking DQN counts updates) or
            ``episodes``.
        epsilon_anneal_steps: As VDN's; 0 (over the run's steps, the paper's linear schedule,
            which the hybrid's network follows too).
        schedule: ``literal`` only: the hybrid's schedule is the run's own already (copies in
            updates, epsilon over the run), with nothing of PyMARL's run to scale.
        grad_clip: Gradient-norm clip (PyMARL 10).
        buffer_size: Replay capacity in joint steps.
        double_q: Double Q-learning targets (off: the paper's spiking Q-learning bootstraps
            from the target network alone).
    """

    lr: Annotated[float, Field(gt=0.0, le=10.0)] = 1e-3
    target_update_every: PosInt = 200
    target_update_unit: Literal["updates", "episodes"] = "updates"
    epsilon_anneal_steps: Annotated[int, Field(ge=0, le=10**9)] = 0
    schedule: Literal["literal"] = "literal"
    grad_clip: Annotated[float, Field(gt=0.0, le=1e6)] = 10.0
    buffer_size: PosInt = 50_000
    double_q: bool = False


class VDNSNNConfig(TwinTrainingConfig):
    """``[algorithms.vdn-snn]``: VDN with the spiking Q-network (LIF settings from ``[neuro]``).

    Attributes:
        guard: Attach the inhibitory safety guard (off: the guard is one of the hybrid's
            safety layers, and the paper's VDN+SNN has no safety layers).
    """

    guard: bool = False


class VDNSNN(VDN):
    """VDN with spiking agent networks."""

    name = "vdn-snn"
    Config = VDNSNNConfig
    backend_kinds = ("neuromorphic",)

    def __init__(self, config: Any, spec: Any) -> None:
        self._windows: dict[bool, Any] = {}  # last window of a training / a no-grad pass
        super().__init__(config, spec)
        self.nbackend = neuromorphic.load_backend(config.neuro.backend)
        self.runner = self.nbackend.build(self.agent.to_spec(), self.n)
        self._stale = False

    def backends(self) -> dict[str, Backend]:
        """The neuromorphic backend its agent networks run on."""
        return {"neuromorphic": self.nbackend}

    def begin_episode(
        self, obs: np.ndarray, *, explore: bool, episode: int, record: bool = False
    ) -> None:
        """Sync a rebuild-only runner with the weights learnt since the last episode."""
        if self._stale:
            self.runner.update_weights(self.agent.to_spec())
            self._stale = False

    def act(self, obs: np.ndarray, *, explore: bool) -> ActResult:
        """Greedy on each agent's Q_i as the backend decodes it (epsilon-greedy in training)."""
        x = agent_inputs(obs, self.n).numpy()
        dec = self.runner.decide(x)
        q = dec.q_values
        actions = dec.actions.astype(np.int64)
        k = self.spec.n_actions
        eps = self.epsilon if explore else 0.0
        if explore:
            rand = self.rng.random(self.n) < eps
            actions = np.where(rand, self.rng.integers(0, k, self.n), actions)
        probs = np.full((self.n, k), eps / k)
        probs[np.arange(self.n), dec.actions] += 1.0 - eps
        gauges = {
            "energy_per_decision_j": float(energy_per_decision(dec, self.runner.spec).mean()),
            "spike_entropy": float(dec.spike_entropy.mean()),
        }
        return ActResult(
            actions, probs, trace={"q_values": q}, timings={"neuro": dec.latency_ms}, gauges=gauges
        )

    def action_scores(self, obs: torch.Tensor) -> torch.Tensor:
        """Q_i as the network's torch twin decodes it, with the surrogate gradient.

        The backend's decision (:meth:`act`) is the argmax of the same network's counts on the
        ``--neuro`` backend; the twin is its declared dynamics (Nengo's LIF here), so the two
        agree up to float32 round-off (``torch-lif`` in float64: > 99% of counts).
        """
        x = agent_inputs(obs, self.n)
        q, _ = self.agent(x.reshape(-1, x.shape[-1]), surrogate=True)
        return q.reshape(*x.shape[:-1], q.shape[-1])

    def observe(self, tr: Any) -> dict[str, float]:
        """VDN's learning step, then the runner gets the new weights."""
        losses = super().observe(tr)
        if losses and self.runner.cheap_weight_sync:
            self.runner.update_weights(self.agent.to_spec())
        self._stale = (self._stale or bool(losses)) and not self.runner.cheap_weight_sync
        return losses

    def restore(self, ckpt: Any) -> None:
        """VDN's restore, then the runner runs the restored weights."""
        super().restore(ckpt)
        self.runner.update_weights(self.agent.to_spec())
        self._stale = False

    def close(self) -> None:
        """Close the runner."""
        self.runner.close()

    def make_agent(self) -> torch.nn.Module:
        """The hybrid's spiking Q-network and readout (``[neuro]``: population, dueling).

        Random init as the hybrid's; the guard per ``[algorithms.vdn-snn] guard``.
        """
        nc = self.config.neuro
        seed = int(self.rng.integers(0, 2**31))
        readout = readout_settings(nc.population, nc.dueling, nc.advantage_scale)
        spec = NetworkSpec.random(
            self.n_in,
            nc.n_hidden,
            self.spec.n_actions,
            seed=seed,
            guard=guard_for(
                self.n_in,
                self.spec.n_actions,
                self.hp.guard,
                velocity_threshold=safe_speed_threshold(self.spec.v_max, self.spec.v_safe),
                population=readout["population"],
                value_group=readout["value_group"],
            ),
            steps=nc.steps_per_decision,
            **readout,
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

    @classmethod
    def stacked_agent_q(
        cls,
        algos: list[VDN],
        nets: list[torch.nn.Module],
        xs: list[torch.Tensor],
        *,
        train: bool,
    ) -> list[torch.Tensor]:
        """Every seed's spiking network in one stacked window (:func:`stack_params`).

        The window's matmuls run batched over the seeds (each slice the same operations as a
        solo window); each seed's counts are decoded by its own readout, and its window kept
        for its :meth:`extra_loss`.
        """
        if not stacks(nets[0]):
            return [a.agent_q(n, x, train=train) for a, n, x in zip(algos, nets, xs, strict=True)]
        qs = []
        for a, (q, window) in zip(algos, stacked_forward(nets, xs, surrogate=train), strict=True):
            a._windows[train] = window
            qs.append(q)
        return qs

    def seed_batch_key(self) -> tuple[Any, ...]:
        """VDN's key and the window's constants (one stacked window runs one set of them)."""
        s = self.agent.spec
        window = (s.steps, s.dt, s.tau_rc, s.tau_ref, s.tau_syn, s.min_voltage, s.threshold)
        return (*super().seed_batch_key(), self.agent.dynamics.name, window, self.agent.alpha)

    def extra_loss(self) -> torch.Tensor:
        """The spike-energy term of the last training pass (a firing probability, in [0, 1])."""
        r, s = self._windows[True], self.agent.spec
        spikes = r.hidden_counts.sum(1) + r.out_counts.sum(1)
        return (
            self.config.neuro.spike_energy_beta * spikes.mean() / ((s.n_hidden + s.n_out) * s.steps)
        )
