"""The quantum latent planner: pi_quantum(z | o) over 64 plans, per agent, trained by gradients.

Per decision step and agent: score the 64 plans from the observation (:func:`plan_costs`),
turn the cost into circuit angles (:mod:`.ansatz`: QAOA by default, the VQC with data
re-uploading as the alternative), measure, and post-select on feasible plans.

**Hard safety (amplitude masking).** Infeasible plans get probability exactly zero: the
measured distribution ``p`` is multiplied by the feasibility mask and renormalised,
``pi(z) = p(z) m(z) / sum_z' p(z') m(z')`` (post-selection: shots that land on an infeasible
plan are discarded). If no feasible plan was observed (all shots infeasible, or an exact
feasible mass below 1e-12), the agent falls back to the uniform distribution over its feasible
set; and if no plan is feasible at all, :func:`plan_costs` has already made the least risky
plans the feasible set.

**Training objective** per agent (gradient *ascent*, ``lr = 0.01`` by default)::

    J(theta) = E_{z ~ pi_theta}[R(z)] - kl_weight * KL(pi_theta || prior)
               - temporal_weight * ||theta - theta_prev||^2

``R`` (per-plan reward estimates, ``[n, 64]``) and ``prior`` are supplied by the trainer; by
default ``R = -C`` and the prior is :func:`plan_prior` (softmax of -C over feasible plans).
``theta_prev`` is the parameter vector before the last update (the paper's temporal penalty).

Gradients (:meth:`QuantumPlanner.gradient`):

* ``"autograd"``: exact, through the torch batched statevector engine (training path);
* ``"parameter-shift"``: every gate angle shifted by +-pi/2, *all* shifted circuits of all
  agents (``n * (2K + 1)`` parameter sets) in one backend call, exact probabilities where the
  backend has them, else ``shots`` samples each. On the exact engine (no backend) a fleet of
  more than :data:`SHIFT_CHUNK_AGENTS` agents goes that many agents per engine call, so the
  engine's working set stays small (with one call on 1,000 agents' 69,000 rows the step took
  1.5x its time by chunks, most of it page faults: ``docs/fleets.md``); a smaller fleet is one
  call, as before.

Both use the closed-form ``dJ/dp`` of the classical post-processing (masking, expected reward,
KL) and the chain rule through the linear angle map ``angles = J(o) theta``; the temporal
penalty's gradient ``-2 lambda (theta - theta_prev)`` is added analytically.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import torch

from qnm_hw.core.errors import FileFormatError, ValidationError
from qnm_hw.hardware.mitigation import Stack, Technique, as_stack
from qnm_hw.hardware.neuromorphic.energy import planner_ops
from qnm_hw.hardware.quantum.ansatz import (
    Ansatz,
    ansatz_features,
    qaoa_ansatz,
    term_signs,
    vqc_ansatz,
)
from qnm_hw.hardware.quantum.preprocess import check_shots
from qnm_hw.hardware.quantum.statevector import BatchedStatevector
from qnm_hw.hybrid.plans import N_PLANS, CostWeights, plan_costs, plan_prior
from qnm_hw.hybrid.split import ObservationMode, observation_split

if TYPE_CHECKING:
    from qnm_hw.hardware.quantum.backend import QuantumBackend

STATE_FORMAT = "qnm-hw-quantum-planner"
STATE_VERSION = 1
_FEASIBLE_EPS = 1e-12
#: Agents per exact-engine call of the parameter-shift batch (64 agents: 4,416 rows at the
#: paper's 34 angles, 18 MiB of phases): linear per agent to 1,000 agents (docs/fleets.md).
SHIFT_CHUNK_AGENTS = 64


@dataclass(frozen=True)
class PlannerConfig:
    """Planner settings (paper defaults).

    Attributes:
        kind: ``qaoa`` (the paper's planner) or ``vqc`` (its data re-uploading alternative).
        n_agents: Agents, each with its own parameters.
        depth: QAOA depth p, or VQC re-uploading layers.
        lr: Learning rate of :meth:`QuantumPlanner.step`.
        kl_weight: Weight of KL(pi || prior).
        temporal_weight: lambda of the temporal penalty ``||theta_t - theta_{t-1}||^2``.
        shots: Shots per circuit for backend sampling.
        seed: Seed of plan sampling.
        prior_temperature: Temperature of the default prior.
        cost_weights: Weights of the plan cost.
        mask: Amplitude masking of infeasible plans (the hard safety layer); False samples
            from the raw measured distribution (used to evaluate with safety layers off).
        observation: ``full``: the plan costs read the whole observation; ``split``: only the
            mission fields (:mod:`qnm_hw.hybrid.split`; feasibility stays on the whole one).
    """

    kind: Literal["qaoa", "vqc"] = "qaoa"
    n_agents: int = 10
    depth: int = 2
    lr: float = 0.01
    kl_weight: float = 0.1
    temporal_weight: float = 0.01
    shots: int = 500
    seed: int = 0
    prior_temperature: float = 0.5
    cost_weights: CostWeights = field(default_factory=CostWeights)
    mask: bool = True
    observation: ObservationMode = "full"

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> PlannerConfig:
        """Inverse of :meth:`to_dict`."""
        data = dict(data)
        data["cost_weights"] = CostWeights(**data.get("cost_weights", {}))
        return cls(**data)


@dataclass(frozen=True)
class PlannerInputs:
    """What a decision step derives from the observations, independent of the parameters.

    Compute it once per step with :meth:`QuantumPlanner.prepare` and pass it instead of the
    observations to :meth:`~QuantumPlanner.sample`, :meth:`~QuantumPlanner.gradient` and
    :meth:`~QuantumPlanner.step` to score the plans only once.

    Attributes:
        costs: ``[n, 64]`` plan costs.
        feasible: ``[n, 64]`` feasibility mask.
        features: ``[n, F]`` ansatz features.
        jacobian: ``[n, K, P]`` d angles / d theta.
    """

    costs: np.ndarray
    feasible: np.ndarray
    features: np.ndarray
    jacobian: np.ndarray


@dataclass(frozen=True)
class PlanSample:
    """Sampled plans.

    Attributes:
        z: int64 ``[n]`` chosen plans (always feasible).
        probs: ``[n, 64]`` masked, renormalised distribution the plans were drawn from.
        counts: int64 ``[n, 64]`` raw measured counts (None on the exact path).
        feasible: bool ``[n, 64]``.
        fallback: bool ``[n]``: the agent had no feasible shot and used the uniform fallback.
    """

    z: np.ndarray
    probs: np.ndarray
    counts: np.ndarray | None
    feasible: np.ndarray
    fallback: np.ndarray


@dataclass(frozen=True)
class StepInfo:
    """Diagnostics of one update, per agent (``[n]`` arrays)."""

    objective: np.ndarray
    expected_reward: np.ndarray
    kl: np.ndarray
    temporal: np.ndarray
    grad_norm: np.ndarray
    method: str


def mask_distribution(probs: np.ndarray, feasible: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Post-select on feasible plans and renormalise; uniform-over-feasible fallback.

    Returns:
        ``(pi [n, 64], fallback [n] bool)``.
    """
    masked = np.where(feasible, probs, 0.0)
    total = masked.sum(axis=1, keepdims=True)
    fallback = total[:, 0] <= _FEASIBLE_EPS
    uniform = feasible / feasible.sum(axis=1, keepdims=True)
    pi = np.where(fallback[:, None], uniform, masked / np.where(total > 0, total, 1.0))
    return pi, fallback


class QuantumPlanner:
    """Per-agent variational plan distributions (see module docstring).

    Args:
        config: Planner settings; keyword overrides (e.g. ``n_agents=4``) are applied on top.

    Attributes:
        shift_chunk: Agents per exact-engine call of the parameter-shift batch (None: all
            agents in one call). A fleet no larger is one call, bit for bit what it was
            before chunking (the paper's 10 agents); a larger one agrees with the one call
            to round-off, not bit for bit: BLAS gives a row's product in the last bits by
            its place in the batch (measured: rows 0..275 of a 276-row and of a 20,000-row
            product differ).
    """

    shift_chunk: int | None = SHIFT_CHUNK_AGENTS

    def __init__(self, config: PlannerConfig | None = None, **overrides: Any) -> None:
        cfg = config or PlannerConfig()
        if overrides:
            cfg = PlannerConfig(**{**cfg.__dict__, **overrides})
        if cfg.kind not in ("qaoa", "vqc"):
            raise ValidationError(f"planner kind must be 'qaoa' or 'vqc', got {cfg.kind!r}")
        if cfg.n_agents < 1 or cfg.depth < 1:
            raise ValidationError("planner needs n_agents >= 1 and depth >= 1")
        if cfg.lr <= 0 or cfg.kl_weight < 0 or cfg.temporal_weight < 0:
            raise ValidationError("planner needs lr > 0, kl_weight >= 0, temporal_weight >= 0")
        check_shots(cfg.shots, what="planner shots")
        self.split = observation_split(cfg.observation)
        self.config = cfg
        self.ansatz: Ansatz = (
            qaoa_ansatz(6, cfg.depth) if cfg.kind == "qaoa" else vqc_ansatz(6, cfg.depth)
        )
        self.engine = BatchedStatevector(self.ansatz)
        init = np.asarray(self.ansatz.init, dtype=np.float64)
        self.params = np.tile(init, (cfg.n_agents, 1))
        self.params_prev = self.params.copy()
        self.rng = np.random.default_rng(cfg.seed)

    @property
    def num_params(self) -> int:
        """Trainable parameters per agent (24 at the paper's settings)."""
        return self.ansatz.num_params

    def classical_ops(self, shots: int, replan_every: int) -> dict[str, float]:
        """Classical operations per decision and agent, for the energy model.

        See :func:`qnm_hw.hardware.neuromorphic.energy.planner_ops` (what is counted and not).
        """
        n_terms = 2 * self.ansatz.num_qubits - 1  # project_cost: every Z and ZZ term
        return planner_ops(
            N_PLANS, n_terms, self.ansatz.num_angles, self.num_params, shots, replan_every
        )

    @property
    def template(self):
        """The parameterised circuit (gate angles as parameters) every agent shares."""
        return self.ansatz.template

    # -- forward --------------------------------------------------------------------------

    def prepare(self, obs: object) -> PlannerInputs:
        """Costs, mask, features and angle Jacobian for ``obs [n_agents, OBS_DIM]``.

        A :class:`PlannerInputs` passed in is returned as is.
        """
        if isinstance(obs, PlannerInputs):
            return obs
        costs, feasible = self.plan_scores(obs)
        if not self.config.mask:
            feasible = np.ones_like(feasible)
        if costs.shape[0] != self.config.n_agents:
            raise ValidationError(
                f"planner holds {self.config.n_agents} agents but got {costs.shape[0]} "
                "observations; pass one row per agent"
            )
        features = ansatz_features(self.ansatz, costs)
        return PlannerInputs(costs, feasible, features, self.ansatz.jacobian(features))

    def plan_scores(self, obs: object) -> tuple[np.ndarray, np.ndarray]:
        """``(costs, feasible)`` ``[n, 64]`` of this planner's view of ``obs`` (mask ignored).

        ``full``: :func:`~qnm_hw.hybrid.plans.plan_costs` of the observation. ``split``: the
        costs of :meth:`~qnm_hw.hybrid.split.ObservationSplit.planner_view` (the mission
        fields only), the feasibility of the whole observation (the safety mask must see the
        obstacles; it is not a decision input).
        """
        costs, feasible = plan_costs(obs, weights=self.config.cost_weights)
        if self.split.mode == "full":
            return costs, feasible
        view = self.split.planner_view(np.asarray(obs, dtype=np.float64))
        return plan_costs(view, weights=self.config.cost_weights)[0], feasible

    def encoded_costs(self, obs: object) -> np.ndarray:
        """``[n, 64]``: the diagonal of the cost the circuit encodes, per plan.

        The circuit sees the plan cost only through its ansatz features, the Walsh coefficients
        of the standardised cost on its terms (:func:`~qnm_hw.hardware.quantum.ansatz.
        project_cost`): for QAOA the cost Hamiltonian ``C_proj = sum_k c_k(o) P_k`` (the Z and
        nearest-neighbour ZZ terms its cost layer applies), for the VQC the Z terms its
        re-uploading reads. Row ``i`` is ``sum_k c_k P_k(z)`` for every plan ``z``.
        """
        inp = self.prepare(obs)
        return inp.features @ term_signs(self.ansatz.num_qubits)[: self.ansatz.num_features]

    def optimal_plans(self, obs: object) -> np.ndarray:
        """int64 ``[n]``: the exact classical optimiser of the cost the circuit encodes.

        Brute force over the 64 plans: per agent, the feasible plan of lowest
        :meth:`encoded_costs` (the ground state of QAOA's cost Hamiltonian among the plans the
        mask lets through; the lowest index on a tie). This is ``[quantum] plans =
        "classical"``: the protocol's ``hybrid~split+planner`` row, QAOA against the exact
        optimiser of the same plan cost.
        """
        inp = self.prepare(obs)
        return np.where(inp.feasible, self.encoded_costs(inp), np.inf).argmin(axis=1)

    def angles(self, obs: object) -> np.ndarray:
        """Gate angles ``[n, K]`` of every agent's circuit at the current parameters."""
        return np.einsum("bkp,bp->bk", self.prepare(obs).jacobian, self.params)

    def distribution(self, obs: object) -> np.ndarray:
        """Exact masked plan distribution ``[n, 64]`` (the batched numpy engine)."""
        inp = self.prepare(obs)
        probs = self.engine.probabilities(self.angles(inp))
        return mask_distribution(probs, inp.feasible)[0]

    def sample(
        self,
        obs: object,
        backend: QuantumBackend | None = None,
        shots: int | None = None,
        mitigation: Stack | Technique | None = None,
    ) -> PlanSample:
        """Sample one plan per agent.

        With a backend, the measured distributions go through ``mitigation`` (a technique or
        stack of :mod:`qnm_hw.hardware.mitigation`: the same route as its expectation values; none:
        the raw frequencies) before masking.

        With a backend, all agents' circuits run as one PUB (``[n, K]`` angles) of ``shots``
        shots; the plan is drawn from the post-selected measured distribution. Without one,
        from the exact masked distribution.
        """
        inp = self.prepare(obs)
        angles = self.angles(inp)
        counts = None
        if backend is None:
            probs = self.engine.probabilities(angles)
        else:
            shots = check_shots(self.config.shots if shots is None else shots)
            res = as_stack(mitigation).execute_distribution(
                backend, self.template, angles, shots=shots
            )
            counts, probs = res.counts, res.probabilities
        pi, fallback = mask_distribution(probs, inp.feasible)
        cdf = np.cumsum(pi, axis=1)
        u = self.rng.random((pi.shape[0], 1)) * cdf[:, -1:]
        z = np.minimum((cdf < u).sum(axis=1), N_PLANS - 1)
        # Guard against round-off landing on a zero-probability (infeasible) plan.
        bad = ~inp.feasible[np.arange(len(z)), z]
        if bad.any():
            z[bad] = np.argmax(pi[bad], axis=1)
        return PlanSample(z.astype(np.int64), pi, counts, inp.feasible, fallback)

    # -- objective and gradients ----------------------------------------------------------

    def _targets(
        self, inp: PlannerInputs, rewards: object, prior: object
    ) -> tuple[np.ndarray, np.ndarray]:
        n = self.config.n_agents
        r = -inp.costs if rewards is None else np.asarray(rewards, dtype=np.float64)
        q = (
            plan_prior(inp.costs, inp.feasible, self.config.prior_temperature)
            if prior is None
            else np.asarray(prior, dtype=np.float64)
        )
        for name, arr in (("rewards", r), ("prior", q)):
            if arr.shape != (n, N_PLANS):
                raise ValidationError(
                    f"{name} must have shape [{n}, {N_PLANS}] (one value per agent and plan), "
                    f"got {list(arr.shape)}"
                )
            if not np.all(np.isfinite(arr)):
                raise ValidationError(f"{name} contain non-finite values")
        if np.any(q < 0) or np.abs(q.sum(axis=1) - 1.0).max() > 1e-6:
            raise ValidationError("prior rows must be probability distributions (>= 0, sum 1)")
        return r, q

    def _plan_objective(
        self, p: np.ndarray, feasible: np.ndarray, rewards: np.ndarray, prior: np.ndarray
    ) -> tuple[np.ndarray, dict[str, np.ndarray], np.ndarray]:
        """The parameter-free part of J, and its exact gradient with respect to the raw ``p``.

        With ``pi = p m / S`` (``S = sum p m``) and ``g = dJ/dpi = R - kl_w (log pi + 1 - log q)``,
        ``dJ/dp_y = m_y / S * (g_y - pi . g)``; where the fallback applies (``S <= 1e-12``) the
        distribution does not depend on ``p`` and the gradient is 0.

        Returns:
            ``(J_plan [n], {"expected_reward", "kl"}, dJ/dp [n, 64])``.
        """
        m = feasible.astype(np.float64)
        masked = p * m
        total = masked.sum(axis=1, keepdims=True)
        fallback = total <= _FEASIBLE_EPS
        safe_total = np.where(fallback, 1.0, total)
        pi = np.where(fallback, m / m.sum(axis=1, keepdims=True), masked / safe_total)
        log_pi = np.log(np.maximum(pi, 1e-300))
        log_q = np.log(np.maximum(prior, 1e-12))
        exp_r = (pi * rewards).sum(axis=1)
        kl = (pi * (log_pi - log_q)).sum(axis=1)
        kw = self.config.kl_weight
        g = rewards - kw * (log_pi + 1.0 - log_q)
        d_p = np.where(fallback, 0.0, m / safe_total * (g - (pi * g).sum(axis=1, keepdims=True)))
        return exp_r - kw * kl, {"expected_reward": exp_r, "kl": kl}, d_p

    def _temporal(self) -> tuple[np.ndarray, np.ndarray]:
        """The temporal penalty ``lambda ||theta - theta_prev||^2`` per agent and its gradient."""
        diff = self.params - self.params_prev
        lam = self.config.temporal_weight
        return lam * (diff**2).sum(axis=1), -2.0 * lam * diff

    def objective(self, obs: object, rewards: object = None, prior: object = None) -> np.ndarray:
        """Exact objective ``J`` per agent ``[n]`` at the current parameters."""
        inp = self.prepare(obs)
        r, q = self._targets(inp, rewards, prior)
        p = self.engine.probabilities(self.angles(inp))
        obj, _, _ = self._plan_objective(p, inp.feasible, r, q)
        return obj - self._temporal()[0]

    def gradient(
        self,
        obs: object,
        rewards: object = None,
        prior: object = None,
        *,
        method: Literal["autograd", "parameter-shift"] = "autograd",
        backend: QuantumBackend | None = None,
        shots: int | None = None,
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """``dJ/dtheta`` ``[n, P]`` and the objective's parts per agent.

        Args:
            obs: ``[n_agents, OBS_DIM]``.
            rewards: ``[n, 64]`` per-plan reward estimates (default ``-costs``).
            prior: ``[n, 64]`` prior distributions (default :func:`plan_prior`).
            method: ``autograd`` (torch engine) or ``parameter-shift``.
            backend: For parameter-shift: run the shifted circuits there (one call); None uses
                the exact numpy engine.
            shots: For parameter-shift on a backend: sample each circuit with this many shots
                instead of exact probabilities (required when the backend has no exact mode).
                The expected-reward part of the gradient is then unbiased; the KL part is a
                plug-in estimate (``log`` of sampled probabilities), biased at small ``shots``.
        """
        if method not in ("autograd", "parameter-shift"):
            raise ValidationError(
                f"gradient method must be 'autograd' or 'parameter-shift', got {method!r}"
            )
        inp = self.prepare(obs)
        r, q = self._targets(inp, rewards, prior)
        angles = self.angles(inp)
        if method == "autograd":
            a = torch.tensor(angles, requires_grad=True)
            p = self.engine.probabilities_torch(a)
            obj, parts, d_p = self._plan_objective(p.detach().numpy(), inp.feasible, r, q)
            # Backpropagate dJ/dp (exact, closed form) through the engine only.
            p.backward(torch.from_numpy(d_p))
            d_angle = a.grad.numpy()
        else:
            d_angle, obj, parts = self._parameter_shift(inp.feasible, angles, r, q, backend, shots)
        temporal, d_temporal = self._temporal()
        # Chain rule through the linear map angles = J(o) theta.
        grad = np.einsum("nkp,nk->np", inp.jacobian, d_angle) + d_temporal
        info = dict(parts)
        info["temporal"] = temporal
        info["objective"] = obj - temporal
        return grad, info

    def shifted_angles(self, angles: np.ndarray) -> np.ndarray:
        """``[n * (2K + 1), K]``: per agent the angles, then +pi/2 and -pi/2 on each angle."""
        n, k = angles.shape
        shifts = np.concatenate(
            [np.zeros((1, k)), 0.5 * np.pi * np.eye(k), -0.5 * np.pi * np.eye(k)], axis=0
        )
        return (angles[:, None, :] + shifts[None, :, :]).reshape(n * (2 * k + 1), k)

    def _shifted_probabilities(self, angles: np.ndarray) -> np.ndarray:
        """Exact probabilities ``[n * (2K + 1), 64]`` of :meth:`shifted_angles`, by chunks.

        :attr:`shift_chunk` agents per engine call (one call for a fleet no larger).
        """
        n = angles.shape[0]
        step = n if self.shift_chunk is None else max(1, int(self.shift_chunk))
        parts = [
            self.engine.probabilities(self.shifted_angles(angles[i : i + step]))
            for i in range(0, n, step)
        ]
        return parts[0] if len(parts) == 1 else np.concatenate(parts)

    def _parameter_shift(self, feasible, angles, rewards, prior, backend, shots):
        n, k = angles.shape
        if backend is None:
            probs = self._shifted_probabilities(angles)
        elif shots is None and backend.exact:
            probs = backend.probabilities(self.template, self.shifted_angles(angles))
        else:
            s = check_shots(self.config.shots if shots is None else shots)
            rows = self.shifted_angles(angles)
            probs = backend.sample_counts(self.template, rows, shots=s) / s
        probs = probs.reshape(n, 2 * k + 1, -1)
        dp = 0.5 * (probs[:, 1 : k + 1] - probs[:, k + 1 :])  # [n, K, 64]
        obj, parts, d_p0 = self._plan_objective(probs[:, 0], feasible, rewards, prior)
        return np.einsum("nkz,nz->nk", dp, d_p0), obj, parts

    def step(
        self,
        obs: object,
        rewards: object = None,
        prior: object = None,
        *,
        method: Literal["autograd", "parameter-shift"] = "autograd",
        backend: QuantumBackend | None = None,
        shots: int | None = None,
    ) -> StepInfo:
        """One gradient-ascent update ``theta += lr * dJ/dtheta``; remembers ``theta_prev``."""
        grad, info = self.gradient(obs, rewards, prior, method=method, backend=backend, shots=shots)
        self.params_prev = self.params.copy()
        self.params = self.params + self.config.lr * grad
        return StepInfo(
            info["objective"],
            info["expected_reward"],
            info["kl"],
            info["temporal"],
            np.linalg.norm(grad, axis=1),
            method,
        )

    # -- state ------------------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        """Plain JSON-able state (no pickles): config, parameters, previous parameters, RNG."""
        return {
            "format": STATE_FORMAT,
            "version": STATE_VERSION,
            "config": self.config.to_dict(),
            "params": self.params.tolist(),
            "params_prev": self.params_prev.tolist(),
            "rng": self.rng.bit_generator.state,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` output; shape and format are checked."""
        if not isinstance(state, dict) or state.get("format") != STATE_FORMAT:
            raise FileFormatError(f"not a quantum planner state (format must be {STATE_FORMAT!r})")
        if state.get("version") != STATE_VERSION:
            raise FileFormatError(
                f"quantum planner state version {state.get('version')!r} is not supported "
                f"(this build reads version {STATE_VERSION})"
            )
        cfg = state.get("config", {})
        if cfg.get("kind") != self.config.kind or cfg.get("depth") != self.config.depth:
            raise ValidationError(
                f"state is for a {cfg.get('kind')} planner of depth {cfg.get('depth')}, this is "
                f"a {self.config.kind} planner of depth {self.config.depth}"
            )
        seen = cfg.get("observation", "full")  # states written before the split: full
        if seen != self.config.observation:
            raise ValidationError(
                f"state is for a planner of observation {seen!r}, this one reads "
                f"{self.config.observation!r}; set [quantum] observation = {seen!r}"
            )
        shape = (self.config.n_agents, self.num_params)
        arrays = {}
        for key in ("params", "params_prev"):
            try:
                arr = np.asarray(state[key], dtype=np.float64)
            except (KeyError, TypeError, ValueError):
                raise FileFormatError(f"planner state has no valid {key!r}") from None
            if arr.shape != shape or not np.all(np.isfinite(arr)):
                raise FileFormatError(f"planner state {key} must be finite {list(shape)}")
            arrays[key] = arr
        self.params, self.params_prev = arrays["params"], arrays["params_prev"]
        if "rng" in state:
            self.rng.bit_generator.state = state["rng"]


class QAOAPlanner(QuantumPlanner):
    """The paper's QAOA planner (p = 2, 6 qubits, linear nearest-neighbour cost terms)."""

    def __init__(self, config: PlannerConfig | None = None, **overrides: Any) -> None:
        super().__init__(config, **{"kind": "qaoa", **overrides})


class VQCPlanner(QuantumPlanner):
    """The paper's alternative ``pi(a|h) = |<a|U(theta, h)|0>|^2`` with data re-uploading."""

    def __init__(self, config: PlannerConfig | None = None, **overrides: Any) -> None:
        super().__init__(config, **{"kind": "vqc", **overrides})


def make_planner(kind: Literal["qaoa", "vqc"] = "qaoa", **overrides: Any) -> QuantumPlanner:
    """A planner of ``kind`` (``planner = "qaoa" | "vqc"`` in a run config)."""
    if kind == "qaoa":
        return QAOAPlanner(**overrides)
    if kind == "vqc":
        return VQCPlanner(**overrides)
    raise ValidationError(f"planner must be 'qaoa' or 'vqc', got {kind!r}")
