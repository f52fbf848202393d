"""Small pieces the baselines share: MLPs, agent-id inputs, a joint replay, checkpoint helpers.

Everything here is plain torch/numpy so each baseline file stays readable top to bottom:

* :class:`MLP` and :func:`agent_inputs` (parameter sharing across agents: one network, the
  observation concatenated with the agent's one-hot id, as in PyMARL's ``obs_agent_id``).
* :class:`JointReplay`: a ring buffer of *joint* transitions (all agents of one step together,
  plus the global state) in numpy arrays, so it is saved in a checkpoint as arrays.
* :func:`dense_macs`: the MACs of a forward pass, for the dense energy model of
  :mod:`qnm_hw.hardware.neuromorphic.energy` (45 nm, modelled) of non-spiking agents.
* :class:`TorchState`: the tensors of modules and optimisers, and the RNG states, in and out of
  a :class:`~qnm_hw.core.checkpoint.Checkpoint`, so a resumed run continues bit for bit.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

import numpy as np
import torch

from qnm_hw.core.checkpoint import Checkpoint
from qnm_hw.core.errors import FileFormatError


class MLP(torch.nn.Module):
    """``in -> hidden -> ... -> out`` with ReLU between layers (no activation on the output).

    Args:
        n_in: Input width.
        n_out: Output width.
        hidden: Hidden widths, e.g. ``(64, 64)``.
        out_gain: Orthogonal-init gain of the last layer (``None``: torch's default init).
    """

    def __init__(
        self,
        n_in: int,
        n_out: int,
        hidden: tuple[int, ...] = (64, 64),
        out_gain: float | None = None,
    ) -> None:
        super().__init__()
        widths = (n_in, *hidden, n_out)
        layers: list[torch.nn.Module] = []
        for i, (a, b) in enumerate(zip(widths[:-1], widths[1:], strict=True)):
            layers.append(torch.nn.Linear(a, b))
            if i < len(widths) - 2:
                layers.append(torch.nn.ReLU())
        self.net = torch.nn.Sequential(*layers)
        if out_gain is not None:  # PPO-style orthogonal init (Engstrom et al. 2020; MAPPO)
            linears = [m for m in self.net if isinstance(m, torch.nn.Linear)]
            for m in linears:
                torch.nn.init.orthogonal_(m.weight, gain=float(np.sqrt(2.0)))
                torch.nn.init.zeros_(m.bias)
            torch.nn.init.orthogonal_(linears[-1].weight, gain=out_gain)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Apply the layers."""
        return self.net(x)


def agent_inputs(obs: np.ndarray | torch.Tensor, n_agents: int) -> torch.Tensor:
    """Observations with each agent's one-hot id appended: ``[..., n, obs_dim + n]``.

    Parameter sharing: one network serves every agent; the id lets it still specialise.
    """
    x = torch.as_tensor(obs, dtype=torch.float32)
    eye = torch.eye(n_agents, dtype=torch.float32).expand(*x.shape[:-2], n_agents, n_agents)
    return torch.cat([x, eye], dim=-1)


def dense_macs(module: torch.nn.Module) -> int:
    """Multiply-accumulates of one forward pass of ``module`` for one input row (Linear layers)."""
    return sum(
        m.in_features * m.out_features for m in module.modules() if isinstance(m, torch.nn.Linear)
    )


def linear_schedule(start: float, end: float, progress: float) -> float:
    """``start`` -> ``end`` linearly as ``progress`` goes 0 -> 1 (clamped)."""
    return start + min(1.0, max(0.0, progress)) * (end - start)


@contextlib.contextmanager
def seeded_torch(seed: int) -> Iterator[None]:
    """Build networks from ``seed`` without disturbing torch's global generator."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        yield


def hard_update(target: torch.nn.Module, source: torch.nn.Module) -> None:
    """Copy ``source``'s weights into ``target``."""
    target.load_state_dict(source.state_dict())


def soft_update(target: torch.nn.Module, source: torch.nn.Module, tau: float) -> None:
    """Polyak averaging ``target <- (1 - tau) target + tau source`` (MADDPG, DDPG)."""
    with torch.no_grad():
        for t, s in zip(target.parameters(), source.parameters(), strict=True):
            t.mul_(1.0 - tau).add_(s, alpha=tau)


class JointReplay:
    """A ring buffer of joint transitions: one row per environment step, all agents together.

    Fields: ``obs [n, obs_dim]``, ``state [state_dim]``, ``actions [n]``, ``rewards [n]``,
    ``next_obs``, ``next_state``, ``alive [n]`` (acted this step), ``next_alive [n]`` (still
    acting after it), ``terminated [n]``. Per-agent rewards are kept; a value-decomposition
    learner sums them into the team reward.
    """

    FIELDS = (
        "obs",
        "state",
        "actions",
        "rewards",
        "next_obs",
        "next_state",
        "alive",
        "next_alive",
        "terminated",
    )

    def __init__(self, capacity: int, n_agents: int, obs_dim: int, state_dim: int) -> None:
        self.capacity = capacity
        f32, n = np.float32, n_agents
        self.obs = np.zeros((capacity, n, obs_dim), f32)
        self.state = np.zeros((capacity, state_dim), f32)
        self.actions = np.zeros((capacity, n), np.int64)
        self.rewards = np.zeros((capacity, n), f32)
        self.next_obs = np.zeros((capacity, n, obs_dim), f32)
        self.next_state = np.zeros((capacity, state_dim), f32)
        self.alive = np.zeros((capacity, n), f32)
        self.next_alive = np.zeros((capacity, n), f32)
        self.terminated = np.zeros((capacity, n), f32)
        self.size = 0
        self.pos = 0

    def add(self, tr: object) -> None:
        """Store one :class:`~qnm_hw.algorithms.base.Transition`."""
        i = self.pos
        self.obs[i], self.state[i] = tr.obs, tr.state
        self.actions[i], self.rewards[i] = tr.actions, tr.rewards
        self.next_obs[i], self.next_state[i] = tr.next_obs, tr.next_state
        self.alive[i] = tr.alive
        self.next_alive[i] = ~(tr.terminated | tr.truncated)
        self.terminated[i] = tr.terminated
        self.pos = (self.pos + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, rng: np.random.Generator, batch: int) -> dict[str, torch.Tensor]:
        """A uniform minibatch of rows as tensors."""
        idx = rng.integers(0, self.size, batch)
        return {f: torch.from_numpy(getattr(self, f)[idx]) for f in self.FIELDS}

    def to_arrays(self, prefix: str = "replay_") -> dict[str, np.ndarray]:
        """The filled rows (and the write position) as arrays for a checkpoint."""
        out = {f"{prefix}{f}": getattr(self, f)[: self.size] for f in self.FIELDS}
        out[f"{prefix}meta"] = np.array([self.capacity, self.size, self.pos], np.int64)
        return out

    def load_arrays(self, arrays: dict[str, np.ndarray], prefix: str = "replay_") -> None:
        """Inverse of :meth:`to_arrays` (shapes are checked)."""
        try:
            capacity, size, pos = (int(v) for v in arrays[f"{prefix}meta"])
            if capacity != self.capacity:
                raise ValueError(f"capacity {capacity} != {self.capacity}")
            for f in self.FIELDS:
                getattr(self, f)[:size] = arrays[f"{prefix}{f}"]
        except (KeyError, ValueError) as err:
            raise FileFormatError(f"replay buffer in the checkpoint does not fit ({err})") from None
        self.size, self.pos = size, pos


class TorchState:
    """Named modules, optimisers and generators <-> checkpoint tensors and JSON state.

    Args:
        modules: Name -> module (online and target networks).
        optimizers: Name -> optimiser.
        generators: Name -> ``torch.Generator`` (sampling noise of the algorithm).
    """

    def __init__(
        self,
        modules: dict[str, torch.nn.Module],
        optimizers: dict[str, torch.optim.Optimizer],
        generators: dict[str, torch.Generator] | None = None,
    ) -> None:
        self.modules, self.optimizers, self.generators = modules, optimizers, generators or {}

    def tensors(self) -> dict[str, torch.Tensor]:
        """Every weight, optimiser moment and generator state as a flat tensor dict."""
        out: dict[str, torch.Tensor] = {}
        for name, m in self.modules.items():
            out.update({f"{name}.{k}": v.detach().clone() for k, v in m.state_dict().items()})
        for name, opt in self.optimizers.items():
            for i, p in enumerate(_params(opt)):
                for k, v in opt.state.get(p, {}).items():
                    out[f"opt.{name}.{i}.{k}"] = torch.as_tensor(v).detach().clone()
        for name, g in self.generators.items():
            out[f"gen.{name}"] = g.get_state()
        return out

    def load(self, tensors: dict[str, torch.Tensor]) -> None:
        """Restore from :meth:`tensors` output."""
        try:
            for name, m in self.modules.items():
                pre = f"{name}."
                m.load_state_dict(
                    {k[len(pre) :]: v for k, v in tensors.items() if k.startswith(pre)}
                )
            for name, opt in self.optimizers.items():
                for i, p in enumerate(_params(opt)):
                    pre = f"opt.{name}.{i}."
                    st = {k[len(pre) :]: v.clone() for k, v in tensors.items() if k.startswith(pre)}
                    if st:
                        opt.state[p] = st
            for name, g in self.generators.items():
                g.set_state(tensors[f"gen.{name}"])
        except (KeyError, RuntimeError, ValueError) as err:
            raise FileFormatError(f"checkpoint does not fit this algorithm ({err})") from None


def _params(opt: torch.optim.Optimizer) -> list[torch.nn.Parameter]:
    return [p for group in opt.param_groups for p in group["params"]]


def grad_norm_clip(params: object, max_norm: float) -> float:
    """Clip the global gradient norm; returns the norm before clipping."""
    return float(torch.nn.utils.clip_grad_norm_(params, max_norm))


def save_learner(
    algo: Any, torch_state: TorchState, counters: tuple[str, ...], replay: JointReplay | None
) -> Checkpoint:
    """The checkpoint every baseline writes.

    Weights, targets, optimiser moments and generators, the replay buffer (if any), the numpy
    RNG state and the named integer counters.
    """
    return Checkpoint(
        tensors=torch_state.tensors(),
        arrays=replay.to_arrays() if replay is not None else {},
        state={
            "algo": algo.name,
            "rng": algo.rng.bit_generator.state,
            **{name: int(getattr(algo, name)) for name in counters},
        },
    )


def load_learner(
    algo: Any,
    ckpt: Checkpoint,
    torch_state: TorchState,
    counters: tuple[str, ...],
    replay: JointReplay | None,
) -> None:
    """Inverse of :func:`save_learner`; a checkpoint of another algorithm is refused."""
    if ckpt.state.get("algo") != algo.name:
        raise FileFormatError(
            f"checkpoint was written by {ckpt.state.get('algo')!r}, not {algo.name!r}"
        )
    torch_state.load(ckpt.tensors)
    if replay is not None:
        replay.load_arrays(ckpt.arrays)
    algo.rng.bit_generator.state = ckpt.state["rng"]
    for name in counters:
        setattr(algo, name, int(ckpt.state[name]))
