"""Spiking Q-learning: :class:`SpikingQNetwork` (surrogate-gradient BPTT) and :class:`SpikingDQN`.

Q is read from the output layer's population-coded spike counts (each action a group of
``population`` LIF neurons; :mod:`qnm_hw.hardware.neuromorphic.spec`), so the trained network
decides with resolution and every backend computes the same readout from its spike counts.

The network runs the :class:`~qnm_hw.hardware.neuromorphic.dynamics.Dynamics` of the backend it is
trained for — Nengo's LIF (the ``torch-lif`` step code), or a target's twin such as the Loihi
emulator's (:mod:`loihi_twin`) — with the fast-sigmoid surrogate, so what is trained is what the
target executes (``to_spec()`` hands the weights to any backend). The learner is generic in
``n_in``: the hybrid trainer feeds observation + plan features.

Loss per batch (the paper's TD loss plus its spike-energy term)::

    L = mean_b (r + gamma (1 - done) max_a' Q(o', a'; theta^-) - Q(o, a; theta))^2
        + beta * mean_b spikes_b / (N_neurons * steps)

The energy term is the batch-mean spike count of hidden and output neurons normalised by the
number of neurons times steps (a firing probability per neuron-step, in [0, 1]), so beta = 0.05
means the same thing for any layer size or window.

**Learning from demonstrations** (DQfD, Hester et al. 2018, "Deep Q-learning from
Demonstrations", AAAI): transitions of a demonstrator (the hybrid's rule-based prior) go to a
separate, permanent demonstration buffer (:meth:`SpikingDQN.observe_demo`). They are first
used alone (:meth:`SpikingDQN.pretrain`, the warm start), then every minibatch mixes a
``demo_ratio`` share of them with the agent's own replay. On demonstration rows the TD loss is
joined by DQfD's large-margin supervised loss::

    J_E = mean_demo [ max_a (Q(o, a) + l(a_E, a)) - Q(o, a_E) ],  l = demo_margin * [a != a_E]

weighted by ``demo_weight``: the demonstrator's action must win by a margin, while TD on all
rows lets the agent's own returns revise it (RL improves on the prior instead of copying it).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch

from qnm_hw.core.errors import FileFormatError, ValidationError
from qnm_hw.core.lockstep import Member
from qnm_hw.hardware.neuromorphic.dynamics import (
    Dynamics,
    NengoLIF,
    WindowParams,
    WindowResult,
    stack_params,
    surrogate_spike,
)
from qnm_hw.hardware.neuromorphic.spec import NetworkSpec, guard_inhibition
from qnm_hw.spiking.guard import guard_for
from qnm_hw.spiking.readout import PopulationReadout, readout_settings

STATE_FORMAT_VERSION = 2  # 2: population readout, guard stored as its inhibition mask


class SpikingQNetwork(PopulationReadout):
    """The spiking Q-network as a torch module (float32), initialised from a :class:`NetworkSpec`.

    Trainable: input->hidden and hidden->output weights, both biases, and the decode of the
    output spike counts (:class:`~qnm_hw.spiking.readout.PopulationReadout`, the readout its
    dense twin shares: scale and offset; with the dueling readout the value scale and offset,
    the advantage scale fixed). Fixed: gains, time constants, and the guard,
    whose inhibitory weights are re-sized from the current output weights on every forward pass
    (no gradient), exactly as :meth:`NetworkSpec.with_guard` does.
    """

    def __init__(
        self,
        spec: NetworkSpec,
        alpha: float = 10.0,
        guard_margin: float = 4.0,
        dynamics: Dynamics | None = None,
    ):
        super().__init__()
        self.dynamics = NengoLIF() if dynamics is None else dynamics
        spec = self.dynamics.conform(spec).validate()
        self.spec = spec
        self.alpha = alpha
        self.guard_margin = guard_margin
        f = lambda a: torch.nn.Parameter(torch.as_tensor(np.array(a), dtype=torch.float32))  # noqa: E731
        self.w_h, self.b_h = f(spec.w_hidden), f(spec.b_hidden)
        self.w_o, self.b_o = f(spec.w_out), f(spec.b_out)
        self.init_readout(
            n_actions=spec.n_actions,
            population=spec.population,
            value_group=spec.value_group,
            decode_scale=spec.decode_scale,
            decode_offset=spec.decode_offset,
            value_scale=spec.value_scale,
        )

        def buf(n, a):
            self.register_buffer(n, torch.as_tensor(np.array(a), dtype=torch.float32))

        buf("gain_h", spec.gain_hidden)
        buf("gain_o", spec.gain_out)
        buf("c_h", spec.c_hidden)
        buf("c_o", spec.c_out)
        self.has_guard = spec.guard is not None
        self._guard_key: tuple[int, ...] | None = None
        self._guard_w: torch.Tensor | None = None
        if self.has_guard:
            buf("w_gi", spec.guard.w_in)
            buf("gain_g", spec.guard.gain)
            buf("bias_g", spec.guard.bias)
            self._inhibits = spec.guard.inhibits()

    def _guard_out(self) -> torch.Tensor:
        # Re-sized only when the output weights changed since the last forward pass (the
        # target network's change every ``target_every`` updates): the version counters of
        # w_o and b_o rise with every in-place write (optimiser steps, load_state_dict).
        key = (self.w_o._version, self.b_o._version, self.w_o.data_ptr(), self.b_o.data_ptr())
        if self._guard_key == key:
            return self._guard_w
        self._guard_key, self._guard_w = key, self._resize_guard()
        return self._guard_w

    def _resize_guard(self) -> torch.Tensor:
        s = self.spec
        w = guard_inhibition(
            self.w_o.detach().numpy(),
            self.b_o.detach().numpy(),
            self.gain_o.numpy(),
            self.c_o.numpy(),
            self._inhibits,
            threshold=s.threshold,
            max_rate=s.max_rate(),
            margin=self.guard_margin,
        )
        return torch.from_numpy(w)

    def params(self) -> WindowParams:
        """The window parameters (threshold folded in) for :func:`run_window`."""
        th = self.spec.threshold
        p = WindowParams(
            w_h=self.w_h,
            gain_h=self.gain_h / th,
            bias_h=self.b_h / th,
            c_h=self.c_h,
            w_o=self.w_o,
            gain_o=self.gain_o / th,
            bias_o=self.b_o / th,
            c_o=self.c_o,
        )
        if self.has_guard:
            p.w_gi, p.gain_g, p.bias_g = self.w_gi, self.gain_g / th, self.bias_g / th
            p.w_go = self._guard_out()
        return p

    def forward(self, x: torch.Tensor, *, surrogate: bool = True):
        """Q-values ``[B, n_actions]`` (population readout) and the window's spike counts.

        Returns:
            ``(q, result)`` with ``result`` a
            :class:`~qnm_hw.hardware.neuromorphic.dynamics.WindowResult`.
        """
        r = self.dynamics.window(
            self.params(),
            x,
            self.spec,
            spike_fn=surrogate_spike(self.alpha) if surrogate else None,
        )
        return self.decode(r.out_counts), r

    def to_spec(self) -> NetworkSpec:
        """The current weights as a :class:`NetworkSpec` (guard re-sized)."""
        d = lambda t: t.detach().numpy().astype(np.float32).copy()  # noqa: E731
        scale, offset, value_scale = self.readout_values()
        spec = self.spec.replace(
            w_hidden=d(self.w_h),
            b_hidden=d(self.b_h),
            w_out=d(self.w_o),
            b_out=d(self.b_o),
            decode_scale=scale,
            decode_offset=offset,
            value_scale=value_scale,
            guard=None,
        )
        return spec.with_guard(self.spec.guard, self.guard_margin)


def stacks(net: SpikingQNetwork) -> bool:
    """Whether seeds of ``net``'s kind run as one stacked window (:func:`stacked_forward`)."""
    return isinstance(net.dynamics, NengoLIF)  # only Nengo's LIF window runs stacked


def stacked_forward(
    nets: list[SpikingQNetwork], xs: list[torch.Tensor], *, surrogate: bool = True
) -> list[tuple[torch.Tensor, WindowResult]]:
    """Each network's forward on its own inputs, as one window stacked over the networks.

    The window's matmuls run batched (:func:`stack_params`; each slice the same operations as
    a network's own window, so the same counts and gradients bit for bit); each network
    decodes its own counts. ``nets`` share their dynamics and window constants (:func:`stacks`).

    Returns:
        ``(q, window)`` per network, as :meth:`SpikingQNetwork.forward` gives them.
    """
    net0 = nets[0]
    spike_fn = surrogate_spike(net0.alpha) if surrogate else None
    p = stack_params([n.params() for n in nets])
    r = net0.dynamics.window(p, torch.stack(xs), net0.spec, spike_fn=spike_fn)
    out = []
    for i, net in enumerate(nets):
        guard = None if r.guard_counts is None else r.guard_counts[i]
        window = WindowResult(r.out_counts[i], r.hidden_counts[i], guard, None)
        out.append((net.decode(window.out_counts), window))
    return out


@dataclass
class DQNConfig:
    """Hyper-parameters of :class:`SpikingDQN` (paper defaults).

    Attributes:
        n_in: Input width (observation + plan features).
        n_out: Actions.
        n_hidden: Hidden LIF neurons.
        gamma: Discount.
        lr: Adam learning rate.
        batch_size: Minibatch size.
        buffer_size: Replay capacity (transitions).
        target_every: Updates between hard target-network copies.
        eps_start: Initial exploration rate.
        eps_end: Final exploration rate.
        eps_decay_steps: Observed transitions over which epsilon decays linearly.
        beta: Spike-energy penalty weight (on normalised spike counts; see module doc).
        alpha: Fast-sigmoid surrogate steepness.
        guard: Attach :func:`default_guard` (None = when the inputs begin with the observation).
        guard_velocity: The guard's velocity threshold (normalised speed above which a repeated
            move is blocked; :func:`~qnm_hw.spiking.guard.safe_speed_threshold`).
        steps: Window steps (dt 1 ms).
        seed: Seed of weights, exploration and replay sampling.
        population: Output neurons per action (the population-coded readout).
        dueling: Dueling readout: a value group beside the action groups
            (:mod:`qnm_hw.hardware.neuromorphic.spec`).
        advantage_scale: The dueling readout's fixed Q per advantage spike (with 8 neurons per
            action and ~2 spikes each, 0.1 gives the DQfD margin 0.8 eight spikes).
        demo_margin: DQfD margin ``l`` of the large-margin loss, in Q units (Hester et al.: 0.8).
        demo_weight: DQfD weight lambda_2 of the large-margin loss (Hester et al.: 1.0).
        demo_ratio: Share of each minibatch drawn from the demonstrations once the agent has
            replay of its own.
        demo_size: Demonstration buffer capacity (transitions).
        count_margin: Spike-count margin the greedy action should win by on every replay row
            (0: off; :meth:`SpikingDQN.count_margin_loss`).
        count_margin_weight: Weight of that hinge (per spike short of the margin).
        obs_fields: The observation fields the inputs begin with, in OBS_FIELDS order (None:
            the whole observation); the guard reads its inputs there
            (:func:`~qnm_hw.spiking.guard.default_guard`). The hybrid's observation split
            (``[quantum] observation = "split"``) gives the network only some fields.
    """

    n_in: int
    n_out: int = 9
    n_hidden: int = 128
    gamma: float = 0.95
    lr: float = 1e-3
    batch_size: int = 32
    buffer_size: int = 50_000
    target_every: int = 200
    eps_start: float = 1.0
    eps_end: float = 0.05
    eps_decay_steps: int = 10_000
    beta: float = 0.05
    alpha: float = 10.0
    guard: bool | None = None
    guard_velocity: float = 0.9
    steps: int = 20
    seed: int = 0
    population: int = 1
    dueling: bool = False
    advantage_scale: float = 0.1
    demo_margin: float = 0.8
    demo_weight: float = 1.0
    demo_ratio: float = 0.25
    demo_size: int = 50_000
    count_margin: float = 0.0
    count_margin_weight: float = 0.1
    obs_fields: tuple[str, ...] | None = None


class ReplayBuffer:
    """A ring buffer of transitions in numpy arrays (storable as npz, no pickle)."""

    FIELDS = ("obs", "action", "reward", "next_obs", "done")

    def __init__(self, capacity: int, n_in: int):
        self.capacity, self.n_in = capacity, n_in
        self.obs = np.zeros((capacity, n_in), np.float32)
        self.action = np.zeros(capacity, np.int64)
        self.reward = np.zeros(capacity, np.float32)
        self.next_obs = np.zeros((capacity, n_in), np.float32)
        self.done = np.zeros(capacity, np.float32)
        self.size = 0
        self.pos = 0

    def add(self, obs, action, reward, next_obs, done) -> None:
        """Add a batch of transitions (arrays with a leading batch axis)."""
        n = len(action)
        idx = (self.pos + np.arange(n)) % self.capacity
        self.obs[idx], self.action[idx], self.reward[idx] = obs, action, reward
        self.next_obs[idx], self.done[idx] = next_obs, done
        self.pos = int((self.pos + n) % self.capacity)
        self.size = int(min(self.size + n, self.capacity))

    def sample(self, rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
        """A uniform minibatch."""
        idx = rng.integers(0, self.size, n)
        return {f: getattr(self, f)[idx] for f in self.FIELDS}

    def to_arrays(self, prefix: str = "replay_") -> dict[str, np.ndarray]:
        """The filled part as named arrays (for a run-directory checkpoint)."""
        arrays = {f"{prefix}{f}": getattr(self, f)[: self.size] for f in self.FIELDS}
        arrays[f"{prefix}meta"] = np.array([self.capacity, self.n_in, self.pos], dtype=np.int64)
        return arrays

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], prefix: str = "replay_") -> ReplayBuffer:
        """Inverse of :meth:`to_arrays`."""
        capacity, n_in, pos = (int(v) for v in arrays[f"{prefix}meta"])
        buf = cls(capacity, n_in)
        size = len(arrays[f"{prefix}action"])
        for f in cls.FIELDS:
            getattr(buf, f)[:size] = arrays[f"{prefix}{f}"]
        buf.size, buf.pos = size, pos
        return buf


def initial_network(c: DQNConfig) -> NetworkSpec:
    """The network a :class:`SpikingDQN` of config ``c`` starts from (seeded, with its guard).

    The one description of the untrained network: the learner starts from it, and the
    neuromorphic calibration jobs calibrate for it when no trained policy is given.
    """
    readout = readout_settings(c.population, c.dueling, c.advantage_scale)
    return NetworkSpec.random(
        c.n_in,
        c.n_hidden,
        c.n_out,
        seed=c.seed,
        guard=guard_for(
            c.n_in,
            c.n_out,
            c.guard,
            population=readout["population"],
            value_group=readout["value_group"],
            velocity_threshold=c.guard_velocity,
            fields=None if c.obs_fields is None else tuple(c.obs_fields),
        ),
        steps=c.steps,
        **readout,
    )


def network_from_state(
    c: DQNConfig, tensors: dict[str, torch.Tensor], dynamics: Dynamics | None = None
) -> NetworkSpec:
    """The online network of a :meth:`SpikingDQN.state_dict` as a :class:`NetworkSpec`.

    Builds the one torch module the weights fit (no learner: no target network, optimiser or
    replay), so reading a trained policy out of a checkpoint costs a forward-pass module.

    Raises:
        FileFormatError: the tensors do not fit the network ``c`` describes.
    """
    net = SpikingQNetwork(initial_network(c), alpha=c.alpha, dynamics=dynamics)
    try:
        net.load_state_dict({k[2:]: v for k, v in tensors.items() if k.startswith("q.")})
    except (RuntimeError, ValueError, TypeError) as err:
        raise FileFormatError(f"learner state does not fit its network ({err})") from None
    return net.to_spec()


class SpikingDQN:
    """DQN over the spiking Q-network: replay, target network, epsilon-greedy, energy penalty."""

    def __init__(
        self,
        config: DQNConfig,
        spec: NetworkSpec | None = None,
        dynamics: Dynamics | None = None,
    ):
        """A learner.

        Args:
            config: Hyper-parameters.
            spec: Initial network (None: a random one).
            dynamics: What the network is trained through (None: Nengo's LIF; a backend's
                ``dynamics()``).
        """
        if config.n_in < 1 or config.n_out < 2:
            raise ValidationError("DQNConfig needs n_in >= 1 and n_out >= 2")
        self.config = c = config
        torch.manual_seed(c.seed)
        self.rng = np.random.default_rng(c.seed)
        # The learner's own torch stream, saved in its state. Not the process-wide one: seeds
        # trained in one process (a seed batch) share that, so it is no seed's own.
        self.torch_rng = torch.Generator().manual_seed(c.seed)
        if spec is None:
            spec = initial_network(c)
        self.q = SpikingQNetwork(spec, alpha=c.alpha, dynamics=dynamics)
        self.target = SpikingQNetwork(spec, alpha=c.alpha, dynamics=dynamics)
        self.target.load_state_dict(self.q.state_dict())
        self.opt = torch.optim.Adam(self.q.parameters(), lr=c.lr)
        self.buffer = ReplayBuffer(c.buffer_size, spec.n_in)
        self.demos = ReplayBuffer(c.demo_size, spec.n_in)
        self.n_observed = 0
        self.n_updates = 0
        self._seed_batch: Member | None = None

    @property
    def epsilon(self) -> float:
        """Current exploration rate (linear decay over observed transitions)."""
        c = self.config
        frac = min(1.0, self.n_observed / max(1, c.eps_decay_steps))
        return c.eps_start + frac * (c.eps_end - c.eps_start)

    def q_values(self, inputs: np.ndarray) -> np.ndarray:
        """Greedy Q-values ``[n, n_out]`` of the online network."""
        x = self.q.spec.check_inputs(inputs)
        with torch.no_grad():
            q, _ = self.q(torch.from_numpy(x), surrogate=False)
        return q.numpy()

    def act(self, inputs: np.ndarray, explore: bool = True) -> np.ndarray:
        """Actions ``[n]``: argmax Q, or uniformly random with probability epsilon."""
        actions = np.argmax(self.q_values(inputs), axis=1)
        if explore:
            rand = self.rng.random(len(actions)) < self.epsilon
            actions[rand] = self.rng.integers(0, self.config.n_out, int(rand.sum()))
        return actions.astype(np.int64)

    def observe(self, obs, actions, rewards, next_obs, dones) -> None:
        """Store a batch of the agent's own transitions (one per agent)."""
        batch = self._checked(obs, actions, rewards, next_obs, dones)
        self.buffer.add(*batch)
        self.n_observed += len(batch[1])

    add = observe

    def observe_demo(self, obs, actions, rewards, next_obs, dones) -> None:
        """Store a batch of demonstrations (the demonstrator's actions and the rewards it got)."""
        self.demos.add(*self._checked(obs, actions, rewards, next_obs, dones))

    def _checked(self, obs, actions, rewards, next_obs, dones) -> tuple[np.ndarray, ...]:
        obs = self.q.spec.check_inputs(obs)
        next_obs = self.q.spec.check_inputs(next_obs, len(obs))
        actions = np.asarray(actions, dtype=np.int64).reshape(-1)
        rewards = np.asarray(rewards, dtype=np.float32).reshape(-1)
        dones = np.asarray(dones, dtype=np.float32).reshape(-1)
        if not (len(actions) == len(rewards) == len(dones) == len(obs)):
            raise ValidationError("observe: obs, actions, rewards, next_obs, dones lengths differ")
        if np.any((actions < 0) | (actions >= self.config.n_out)):
            raise ValidationError(f"observe: actions must lie in 0..{self.config.n_out - 1}")
        if not np.all(np.isfinite(rewards)):
            raise ValidationError("observe: rewards contain NaN or infinite values")
        return obs, actions, rewards, next_obs, dones

    def _minibatch(self, demo_only: bool) -> tuple[dict[str, np.ndarray], int] | None:
        """A minibatch and how many of its first rows are demonstrations (None: too little data).

        Demonstrations fill ``demo_ratio`` of the batch (all of it in pre-training, or while
        the agent's replay is smaller than its share).
        """
        c = self.config
        n_demo = 0
        if self.demos.size:
            n_demo = c.batch_size if demo_only else int(round(c.demo_ratio * c.batch_size))
            if self.buffer.size < c.batch_size - n_demo:
                n_demo = c.batch_size
        elif demo_only or self.buffer.size < c.batch_size:
            return None
        parts = []
        if n_demo:
            parts.append(self.demos.sample(self.rng, n_demo))
        if c.batch_size - n_demo:
            parts.append(self.buffer.sample(self.rng, c.batch_size - n_demo))
        return {f: np.concatenate([p[f] for p in parts]) for f in ReplayBuffer.FIELDS}, n_demo

    def pretrain(self, updates: int) -> dict[str, float]:
        """DQfD pre-training: ``updates`` steps on demonstrations only (the warm start)."""
        losses: dict[str, float] = {}
        for _ in range(updates):
            losses = self.update(demo_only=True) or losses
        return losses

    def margin_loss(self, q: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """DQfD's large-margin loss ``max_a (Q + l(a_E, a)) - Q(a_E)``, mean over rows."""
        margin = torch.full_like(q, self.config.demo_margin)
        margin.scatter_(1, actions[:, None], 0.0)
        return ((q + margin).max(dim=1).values - q.gather(1, actions[:, None])[:, 0]).mean()

    def count_margin_loss(self, out_counts: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        """Hinge on the greedy action's spike-count lead, pushing only the other actions down.

        ``mean relu(min(c[a*], m) - (c[a*] - max_{a != a*} c[a]))`` with ``a*`` the network's
        own greedy action (argmax Q), ``c`` the per-action spike counts and ``m`` the
        ``count_margin``; ``a*`` and ``c[a*]`` carry no gradient. It labels nothing: the
        decision stays the network's, the actions within ``m`` spikes of it are pushed down,
        so it survives a target whose spike counts differ from the trained dynamics' by a
        few spikes (the Loihi emulator's whole-step refractory period, which bites near the
        maximum rate): the demo's Nengo-trained policies agree with their chip twin on 0.895
        of decisions, 0.960 trained with margin 4 at weight 0.3, at the same return (5 paired
        seeds, ``bench/results/ports/nengo_count_margin_training.md``).

        Why only down: pushing ``c[a*]`` up as well raises ``Q(a*)`` against the TD target
        and feeds back through the greedy choice; on the demo preset (seed 0, margin 4) that
        version collapsed the policy at weight 0.5 (return 62 -> 27) and 1.0 (-> 8), this one
        kept it (60 at weight 1.0, where it falls silent on 13% of decisions: keep the weight
        low). The clamp at ``c[a*]`` asks a winner with fewer than ``m`` spikes only for
        silence of the others, not for spikes below zero.
        """
        c = self.q.action_counts(out_counts)
        greedy = q.detach().argmax(dim=1)
        own = c.gather(1, greedy[:, None])[:, 0].detach()
        others = c.masked_fill(torch.nn.functional.one_hot(greedy, c.shape[1]).bool(), -1e9)
        need = torch.clamp(own, max=self.config.count_margin)
        return torch.relu(need - (own - others.max(dim=1).values)).mean()

    def update(self, *, demo_only: bool = False) -> dict[str, float]:
        """One gradient step on a replay minibatch; {} until there is a batch to learn from.

        In a seed batch (:meth:`join_seed_batch`) the step is taken together with the other
        seeds' (:meth:`stacked_update`), to the same bits.

        Args:
            demo_only: Sample demonstrations only (pre-training).
        """
        drawn = self._minibatch(demo_only)
        if drawn is None:
            return {}
        if self._seed_batch is not None:
            key = self.seed_batch_key()
            return self._seed_batch.call(key, SpikingDQN.stacked_update, (self, drawn))
        return self._update_on(drawn)

    def _update_on(self, drawn: tuple[dict[str, np.ndarray], int]) -> dict[str, float]:
        """The gradient step of :meth:`update` on the minibatch this learner drew."""
        b, n_demo = drawn
        with torch.inference_mode():
            # inference_mode, not no_grad: no version counters or view tracking, the same
            # values, the target window 7-9% faster (bench/results/levers.json).
            q_next, _ = self.target(torch.from_numpy(b["next_obs"]), surrogate=False)
            target = self._td_target(b, q_next)
        q, r = self.q(torch.from_numpy(b["obs"]))
        loss, stats = self._loss(b, n_demo, target, q, r)
        self.opt.zero_grad()
        loss.backward()
        return self._step(loss, stats)

    def _td_target(self, b: dict[str, np.ndarray], q_next: torch.Tensor) -> torch.Tensor:
        """``r + gamma (1 - done) max_a' Q(o', a'; theta^-)`` (read only by the loss)."""
        done = torch.from_numpy(b["done"])
        best = q_next.max(dim=1).values
        return torch.from_numpy(b["reward"]) + self.config.gamma * (1.0 - done) * best

    def _loss(
        self,
        b: dict[str, np.ndarray],
        n_demo: int,
        target: torch.Tensor,
        q: torch.Tensor,
        r: WindowResult,
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """The learner's loss on one minibatch (its first ``n_demo`` rows demonstrations)."""
        c, spec = self.config, self.q.spec
        act = torch.from_numpy(b["action"])
        q_a = q.gather(1, act[:, None])[:, 0]
        td = torch.mean((target - q_a) ** 2)
        n_neurons = spec.n_hidden + spec.n_out
        energy = (r.hidden_counts.sum(1) + r.out_counts.sum(1)).mean() / (n_neurons * spec.steps)
        loss = td + c.beta * energy
        margin = self.margin_loss(q[:n_demo], act[:n_demo]) if n_demo else torch.zeros(())
        loss = loss + c.demo_weight * margin
        lead = self.count_margin_loss(r.out_counts, q) if c.count_margin else torch.zeros(())
        loss = loss + c.count_margin_weight * lead
        stats = {"td_loss": td, "energy": energy, "margin_loss": margin, "count_margin_loss": lead}
        return loss, {**stats, "q_mean": q.mean()}

    def _step(self, loss: torch.Tensor, stats: dict[str, torch.Tensor]) -> dict[str, float]:
        """The optimiser step after the backward pass; the target copy; the step's losses."""
        self.opt.step()
        self.n_updates += 1
        if self.n_updates % self.config.target_every == 0:
            self.target.load_state_dict(self.q.state_dict())
        return {"loss": float(loss.detach()), **{k: float(v.detach()) for k, v in stats.items()}}

    def join_seed_batch(self, member: Member) -> None:
        """From now on, take the learning updates together with ``member``'s other seeds."""
        self._seed_batch = member

    def seed_batch_key(self) -> tuple[Any, ...]:
        """What seeds must share to update in one stacked window: shapes, dynamics, constants."""
        s, c = self.q.spec, self.config
        guard = None if s.guard is None else tuple(s.guard.w_in.shape)
        window = (s.steps, s.dt, s.tau_rc, s.tau_ref, s.tau_syn, s.min_voltage, s.threshold)
        shapes = (c.batch_size, s.n_in, s.n_hidden, s.n_out, guard)
        return (SpikingDQN, self.q.dynamics.name, shapes, window, self.q.alpha)

    @staticmethod
    def stacked_update(
        items: list[tuple[SpikingDQN, tuple[dict[str, np.ndarray], int]]],
    ) -> list[dict[str, float]]:
        """:meth:`update` of several seeds at once, each to the bits of its own.

        ``items``: each seed's learner and the minibatch it drew (from its own generator). The
        target and online windows run once for all seeds (:func:`stacked_forward`); losses and
        optimiser steps are each seed's own; one backward pass reaches every seed's weights.
        A group of one seed, or dynamics that do not stack, take the solo step.
        """
        dqns = [d for d, _ in items]
        if len(items) == 1 or not stacks(dqns[0].q):
            return [d._update_on(drawn) for d, drawn in items]
        batches = [b for _, (b, _) in items]
        with torch.inference_mode():
            nxt = [torch.from_numpy(b["next_obs"]) for b in batches]
            ahead = stacked_forward([d.target for d in dqns], nxt, surrogate=False)
            targets = [
                d._td_target(b, q) for d, b, (q, _) in zip(dqns, batches, ahead, strict=True)
            ]
        now = stacked_forward([d.q for d in dqns], [torch.from_numpy(b["obs"]) for b in batches])
        parts = [
            d._loss(b, n_demo, target, q, r)
            for (d, (b, n_demo)), target, (q, r) in zip(items, targets, now, strict=True)
        ]
        for d in dqns:
            d.opt.zero_grad()
        torch.autograd.backward([loss for loss, _ in parts])
        return [d._step(loss, stats) for d, (loss, stats) in zip(dqns, parts, strict=True)]

    def to_spec(self) -> NetworkSpec:
        """The online network as a :class:`NetworkSpec` (for runners and NIR export)."""
        return self.q.to_spec()

    # ---------------------------------------------------------------- checkpoints
    def state_dict(self) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
        """``(tensors, meta)``: tensors for safetensors, meta (scalars, RNG state) for JSON."""
        tensors = {f"q.{k}": v.detach().clone() for k, v in self.q.state_dict().items()}
        tensors.update(
            {f"target.{k}": v.detach().clone() for k, v in self.target.state_dict().items()}
        )
        names = {id(p): n for n, p in self.q.named_parameters()}
        for group in self.opt.param_groups:
            for p in group["params"]:
                for k, v in self.opt.state.get(p, {}).items():
                    tensors[f"opt.{names[id(p)]}.{k}"] = torch.as_tensor(v).detach().clone()
        tensors["torch_rng"] = self.torch_rng.get_state()
        meta = {
            "format_version": STATE_FORMAT_VERSION,
            "config": asdict(self.config),
            "n_observed": self.n_observed,
            "n_updates": self.n_updates,
            "numpy_rng": self.rng.bit_generator.state,
        }
        return tensors, meta

    def load_state_dict(self, tensors: dict[str, torch.Tensor], meta: dict[str, Any]) -> None:
        """Restore from :meth:`state_dict` output (validated; raises FileFormatError)."""
        if meta.get("format_version") != STATE_FORMAT_VERSION:
            raise FileFormatError(
                f"learner state has format_version {meta.get('format_version')!r}, "
                f"this version reads {STATE_FORMAT_VERSION}"
            )
        try:
            self.q.load_state_dict({k[2:]: v for k, v in tensors.items() if k.startswith("q.")})
            self.target.load_state_dict(
                {k[7:]: v for k, v in tensors.items() if k.startswith("target.")}
            )
            for n, p in self.q.named_parameters():
                st = {k.split(".")[-1]: v for k, v in tensors.items() if k.startswith(f"opt.{n}.")}
                if st:
                    self.opt.state[p] = {k: v.clone() for k, v in st.items()}
            self.torch_rng.set_state(tensors["torch_rng"])
            self.rng.bit_generator.state = meta["numpy_rng"]
        except (KeyError, RuntimeError, ValueError, TypeError) as err:
            raise FileFormatError(f"learner state does not fit this learner ({err})") from None
        self.n_observed = int(meta["n_observed"])
        self.n_updates = int(meta["n_updates"])


def finetune_loss(
    net: SpikingQNetwork, x: torch.Tensor, labels: torch.Tensor, margin: float
) -> torch.Tensor:
    """:func:`margin_finetune`'s objective on a batch of inputs and labels.

    The spike-count margin hinge ``relu(margin - (count[label] - max_other))`` plus 0.1 x the
    cross-entropy of the counts.
    """
    _, r = net(x)
    c = net.action_counts(r.out_counts)
    own = c.gather(1, labels[:, None])[:, 0]
    other = c.masked_fill(torch.nn.functional.one_hot(labels, c.shape[1]).bool(), -1e9)
    hinge = torch.relu(margin - (own - other.max(1).values)).mean()
    return hinge + 0.1 * torch.nn.functional.cross_entropy(c, labels)


def _finetune_labels(
    net: SpikingQNetwork, x: torch.Tensor, labels: np.ndarray | None
) -> torch.Tensor:
    """:func:`margin_finetune`'s labels: the network's own greedy actions, or checked ones."""
    if labels is None:
        with torch.no_grad():
            return torch.argmax(net(x, surrogate=False)[0], dim=1)
    out = torch.as_tensor(np.asarray(labels), dtype=torch.int64)
    n_act = net.spec.n_actions
    if out.shape != (len(x),) or out.min() < 0 or out.max() >= n_act:
        raise ValidationError(f"labels must be [{len(x)}] actions in 0..{n_act - 1}")
    return out


def margin_finetune(
    spec: NetworkSpec,
    inputs: np.ndarray,
    labels: np.ndarray | None = None,
    *,
    margin: float = 2.0,
    iters: int = 150,
    lr: float = 3e-3,
    batch: int = 128,
    seed: int = 0,
    dynamics: Dynamics | None = None,
    validation: tuple[np.ndarray, np.ndarray] | None = None,
    check_every: int = 25,
    patience: int | None = None,
    scores: dict[str, float] | None = None,
) -> NetworkSpec:
    """Hardware-robustness fine-tuning: keep the policy, widen its output spike margins.

    Labels are the network's own greedy actions on ``inputs`` (recorded observations), or the
    given ``labels`` (distilling a teacher policy into the network); the loss
    is a hinge on the spike-count margin ``count[label] - max_other >= margin`` plus the
    cross-entropy of the counts. A decision decided by ``margin`` spikes survives the +-1 spike
    discrepancies of a discretised chip (Loihi's whole-step refractory period, integer state),
    so emulator/hardware argmax agreement with Nengo rises while the policy stays the same.
    Guarded outputs of an input keep their label (the guard silences them anyway).
    ``dynamics`` (None = Nengo's LIF) is what the margins are trained on: a target's twin
    makes them margins of the target's own integer spike counts.

    ``validation`` (held-out inputs and labels, e.g. other episodes than ``inputs``): the
    weights are scored on it before training and every ``check_every`` iterations, and the
    best scoring ones are returned (the untuned network unless some iterate agrees strictly
    better). Measured on a Nengo-trained demo policy ported to the Loihi emulator, the last
    iterate fitted its own calibration decisions (0.69 -> 0.87) while held-out agreement fell
    (0.74 -> 0.64): without a held-out check the fine-tune can make a port worse.

    ``patience`` (with ``validation``): stop once that many checks in a row found no better
    weights (early stopping; None runs all ``iters``). The weights returned are the best
    scored either way, so stopping changes them only if a later check would have beaten
    every earlier one.

    ``scores`` (a dict, with ``validation``): filled with the held-out agreement of the start
    (``start``) and of the returned weights (``returned``), as scored here (a caller need not
    run the network over the held-out decisions again), and the iterations run
    (``iterations``).

    Returns:
        The fine-tuned spec (same shapes; guard re-sized).
    """
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    net = SpikingQNetwork(spec, dynamics=dynamics)
    x_all = torch.from_numpy(spec.check_inputs(inputs))
    labels = _finetune_labels(net, x_all, labels)
    opt = torch.optim.Adam([net.w_h, net.b_h, net.w_o, net.b_o], lr=lr)
    best, start_score, stale, it = None, 0.0, 0, 0
    if validation is not None:
        start_score = greedy_agreement(net, *validation)
        best = (start_score, net.to_spec())
    while it < iters and (patience is None or stale < patience):
        it += 1
        idx = torch.from_numpy(rng.integers(0, len(x_all), min(batch, len(x_all))))
        loss = finetune_loss(net, x_all[idx], labels[idx], margin)
        opt.zero_grad()
        loss.backward()
        opt.step()
        if best is not None and it % check_every == 0:
            score = greedy_agreement(net, *validation)
            stale = 0 if score > best[0] else stale + 1
            if score > best[0]:
                best = (score, net.to_spec())
    if best is None:
        return net.to_spec()
    if scores is not None:
        scores.update(start=start_score, returned=best[0], iterations=it)
    return best[1]


def choose_refractory(
    spec: NetworkSpec, inputs: np.ndarray, labels: np.ndarray, dynamics: Dynamics
) -> tuple[NetworkSpec, dict[float, float]]:
    """The spec with the refractory period, of the target's choices, that best keeps ``labels``.

    A target that rounds the refractory period (Loihi: whole steps) executes a network trained
    with Nengo's sub-step refractory period either slower or faster than it was trained
    (:meth:`Dynamics.refractory_choices`); each choice is run through the target's twin on
    ``inputs`` and the one whose greedy actions agree most with ``labels`` is kept (the spec's
    own on a tie). The guard is re-sized for the chosen period (its inhibition is sized for
    the maximum rate, which the period sets).

    Returns:
        ``(spec, {refractory period: agreement})``.
    """
    scores: dict[float, float] = {}
    best = None
    for tau_ref in dynamics.refractory_choices(spec):
        cand = spec.replace(tau_ref=tau_ref).with_guard(spec.guard)
        scores[tau_ref] = greedy_agreement(SpikingQNetwork(cand, dynamics=dynamics), inputs, labels)
        if best is None or scores[tau_ref] > best[0]:
            best = (scores[tau_ref], cand)
    return best[1], scores


#: Rows per window call when :func:`greedy_agreement` judges a network: a window's working set is
#: ``[steps, rows, neurons]`` float64 tensors (49 MB each for 2,400 rows on the Loihi twin, fresh
#: pages on every call). 64-row calls decide the same actions, spike for spike (each row's window
#: is its own), at 0.46 s instead of 0.89 s of CPU for a port's 2,400 held-out decisions
#: (docs/porting.md, "How long a port takes").
AGREEMENT_CHUNK_ROWS = 64


def greedy_agreement(net: SpikingQNetwork, inputs: np.ndarray, labels: np.ndarray) -> float:
    """Fraction of ``inputs`` on which the network's greedy action is ``labels`` (no gradient).

    The rows go through the network AGREEMENT_CHUNK_ROWS at a time (the same actions as one
    call: each row's window is computed on its own).
    """
    x = torch.from_numpy(net.spec.check_inputs(inputs))
    with torch.inference_mode():  # as the target window of an update: the same values, faster
        actions = [
            net(x[i : i + AGREEMENT_CHUNK_ROWS], surrogate=False)[0].argmax(dim=1)
            for i in range(0, max(len(x), 1), AGREEMENT_CHUNK_ROWS)
        ]
    return float(np.mean(torch.cat(actions).numpy() == np.asarray(labels)))
