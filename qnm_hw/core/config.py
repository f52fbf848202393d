"""Run configuration: one TOML file (or a shipped preset), validated on load, overridable by flags.

A run config has one table per part of the system. Every key is checked (unknown keys are
errors, so a typo never silently falls back to a default); ranges are checked too. Presets:

* ``paper`` — every setting of the paper's experiment (DESIGN.md's table).
* ``demo`` — the same stack, small enough to finish in a few minutes on 2 cores.

Resolution order: preset (default ``demo``) < ``--config FILE`` < command-line flags.
"""

from __future__ import annotations

import math
import os
import tomllib
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

import pydantic
import tomli_w
from pydantic import Field

from qnm_hw.core.atomic import write_bytes_atomic
from qnm_hw.core.errors import ConfigError
from qnm_hw.core.registry import validate_model

PRESETS = ("demo", "paper")
MAX_CONFIG_BYTES = 1 << 20


class _Section(pydantic.BaseModel):
    model_config = pydantic.ConfigDict(extra="forbid", validate_assignment=True)

    @pydantic.field_validator("*", mode="before")
    @classmethod
    def _finite(cls, value: Any) -> Any:
        # TOML admits nan and inf; no setting of ours means anything with them.
        if isinstance(value, float) and not math.isfinite(value):
            raise ValueError("must be a finite number")
        return value


PosInt = Annotated[int, Field(ge=1, le=10_000_000)]
Prob = Annotated[float, Field(ge=0.0, le=1.0)]


class EnvConfig(_Section):
    """The forest UAV environment (``qnm_hw.env.forest_uav_v0``).

    Attributes:
        size: Voxel grid (X, Y, Z).
        n_agents: Number of UAVs.
        max_cycles: Episode length in steps (the paper's trajectory figure shows 50).
        sensor_radius: Local sensing radius in cells.
        options: Further keyword arguments of the environment constructor, checked by it.
    """

    size: tuple[Annotated[int, Field(ge=4, le=512)], ...] = (40, 40, 10)
    n_agents: Annotated[int, Field(ge=1, le=256)] = 10
    max_cycles: Annotated[int, Field(ge=1, le=100_000)] = 50
    sensor_radius: Annotated[int, Field(ge=1, le=16)] = 3
    options: dict[str, Any] = Field(default_factory=dict)

    @pydantic.field_validator("size")
    @classmethod
    def _three(cls, value: tuple[int, ...]) -> tuple[int, ...]:
        if len(value) != 3:
            raise ValueError("must be three integers [X, Y, Z]")
        return value


class QuantumConfig(_Section):
    """The quantum latent planner.

    Attributes:
        backend: Quantum backend profile name or path (``qnm-hw backends`` lists them).
        planner: ``qaoa`` (the paper's QAOA latent planner) or ``vqc`` (data re-uploading VQC).
        n_qubits: Qubits per agent; 6 gives 64 latent plans.
        depth: QAOA depth p.
        shots: Shots per circuit execution.
        lr: Parameter-shift learning rate.
        temporal_penalty: Weight of ||theta_t - theta_{t-1}||^2.
        mitigation: Techniques applied in order (``readout``, ``zne``), or ``auto`` to use the
            calibration record's recommendation for this shot budget.
        replan_every: Hold a plan for k steps (temporal abstraction for hybrid latency).
        amplitude_masking: Give infeasible plans zero probability.
        gradient_on: Where the planner's parameter-shift circuits run: ``exact`` (the batched
            statevector engine, exact and cheap) or ``backend`` (all shifted circuits of all
            agents in one call on the configured quantum backend).
    """

    backend: str = "aer-noisy"
    planner: Literal["qaoa", "vqc"] = "qaoa"
    n_qubits: Literal[6] = 6
    depth: Annotated[int, Field(ge=1, le=10)] = 2
    shots: Annotated[int, Field(ge=1, le=1_000_000)] = 500
    lr: Annotated[float, Field(gt=0.0, le=10.0)] = 0.01
    temporal_penalty: Annotated[float, Field(ge=0.0, le=100.0)] = 0.1
    mitigation: list[Literal["readout", "zne"]] | Literal["auto"] = Field(default_factory=list)
    replan_every: Annotated[int, Field(ge=1, le=1000)] = 5
    amplitude_masking: bool = True
    gradient_on: Literal["exact", "backend"] = "exact"


class NeuroConfig(_Section):
    """The spiking Q-network (3 layers: input - hidden LIF - output LIF).

    Attributes:
        backend: Neuromorphic backend profile name or path.
        n_hidden: Hidden LIF neurons.
        tau_rc: Membrane time constant (s); Nengo's default.
        tau_ref: Refractory period (s).
        tau_syn: Synaptic time constant (s).
        threshold: Spike threshold (normalised membrane voltage).
        dt: Simulator time step (s).
        steps_per_decision: Simulation steps per decision window.
        lr: Adam learning rate.
        spike_energy_beta: Weight of the spike-energy penalty.
        surrogate_alpha: Steepness of the fast-sigmoid surrogate derivative.
        target_update_every: Learner updates between target-network syncs.
        replay_size: Replay buffer capacity (transitions).
        guard: Build the inhibitory safety guard into the network.
    """

    backend: str = "nengo-cpu"
    n_hidden: Annotated[int, Field(ge=1, le=100_000)] = 128
    tau_rc: Annotated[float, Field(gt=0.0, le=10.0)] = 0.02
    tau_ref: Annotated[float, Field(ge=0.0, le=1.0)] = 0.002
    tau_syn: Annotated[float, Field(ge=0.0, le=10.0)] = 0.01
    threshold: Annotated[float, Field(gt=0.0, le=1000.0)] = 1.0
    dt: Annotated[float, Field(gt=0.0, le=0.1)] = 0.001
    steps_per_decision: Annotated[int, Field(ge=1, le=10_000)] = 20
    lr: Annotated[float, Field(gt=0.0, le=10.0)] = 1e-3
    spike_energy_beta: Annotated[float, Field(ge=0.0, le=100.0)] = 0.05
    surrogate_alpha: Annotated[float, Field(gt=0.0, le=1000.0)] = 10.0
    target_update_every: PosInt = 200
    replay_size: PosInt = 50_000
    guard: bool = True


class TrainConfig(_Section):
    """Training schedule (CTDE).

    Attributes:
        episodes: Training episodes.
        batch_size: Replay minibatch size.
        gamma: Discount factor.
        epsilon_start: Initial exploration rate.
        epsilon_end: Final exploration rate (linear decay over the run).
        updates_per_step: Learner updates per environment step.
        eval_every: Evaluate without exploration every k episodes.
        eval_episodes: Episodes per evaluation.
        checkpoint_every: Episodes between checkpoints.
        keep_checkpoints: Newest checkpoints kept on disk (older ones are removed); two, so a
            kill while the newest is written still leaves a verified one.
    """

    episodes: PosInt = 200
    batch_size: PosInt = 32
    gamma: Prob = 0.95
    epsilon_start: Prob = 1.0
    epsilon_end: Prob = 0.05
    updates_per_step: Annotated[int, Field(ge=0, le=1000)] = 1
    eval_every: PosInt = 10
    eval_episodes: PosInt = 1
    checkpoint_every: PosInt = 1
    keep_checkpoints: Annotated[int, Field(ge=1, le=100_000)] = 2


class SafetyConfig(_Section):
    """Safety constraints and the layered safety mechanisms (each switchable).

    Attributes:
        delta: Maximum average violation rate.
        kl_weight: Weight lambda of KL(pi_quantum || pi_prior).
        lagrangian: Drive the violation rate below delta with a Lagrange multiplier.
        lagrange_lr: Step size of the multiplier update.
        lagrange_max: Clamp of the multiplier.
        spiking_guard: Inhibitory spiking guard active at execution.
        fusion: Vote between quantum plan, spiking action and prior, with failover.
        entropy_threshold: Quantum outcome entropy (fraction of max) above which to fail over.
        irregularity_threshold: Normalised output spike entropy (1 = no preference, or silent)
            above which the spiking decision is irregular and the agent fails over.
        retries: Backend retries before failover.
        timeout_s: Backend call timeout.
        smoothing: Spike-rate moving-average window for action smoothing (1 = off).
    """

    delta: Prob = 0.02
    kl_weight: Annotated[float, Field(ge=0.0, le=100.0)] = 0.1
    lagrangian: bool = True
    lagrange_lr: Annotated[float, Field(ge=0.0, le=100.0)] = 0.05
    lagrange_max: Annotated[float, Field(ge=0.0, le=1e6)] = 10.0
    spiking_guard: bool = True
    fusion: bool = True
    entropy_threshold: Prob = 0.95
    irregularity_threshold: Prob = 0.99
    retries: Annotated[int, Field(ge=0, le=20)] = 2
    timeout_s: Annotated[float, Field(gt=0.0, le=3600.0)] = 30.0
    smoothing: Annotated[int, Field(ge=1, le=100)] = 3


class ValueDecompositionConfig(_Section):
    """QMIX and VDN (PyMARL defaults: Rashid et al. 2018; Samvelyan et al. 2019, ``qmix.yaml``).

    Attributes:
        lr: RMSprop learning rate (PyMARL 0.0005).
        optim_alpha: RMSprop smoothing (PyMARL 0.99).
        optim_eps: RMSprop epsilon (PyMARL 1e-5).
        hidden: Agent network hidden width (PyMARL ``rnn_hidden_dim`` 64; here a 2-layer MLP).
        mixing_embed_dim: QMIX mixing-network width (PyMARL 32; VDN ignores it).
        hypernet_embed: QMIX hypernetwork hidden width (PyMARL 64; VDN ignores it).
        target_update_every: Learner updates between target copies (PyMARL: 200 episodes;
            counted in updates here because the budgets are ~10^2 episodes).
        grad_clip: Gradient-norm clip (PyMARL 10).
        double_q: Double Q-learning targets (PyMARL ``double_q: True``).
        buffer_size: Replay capacity in joint steps (PyMARL: 5000 episodes).
    """

    lr: Annotated[float, Field(gt=0.0, le=10.0)] = 5e-4
    optim_alpha: Prob = 0.99
    optim_eps: Annotated[float, Field(gt=0.0, le=1.0)] = 1e-5
    hidden: PosInt = 64
    mixing_embed_dim: PosInt = 32
    hypernet_embed: PosInt = 64
    target_update_every: PosInt = 200
    grad_clip: Annotated[float, Field(gt=0.0, le=1e6)] = 10.0
    double_q: bool = True
    buffer_size: PosInt = 50_000


class VDNSNNConfig(_Section):
    """VDN with the spiking Q-network as agent network (LIF settings from ``[neuro]``).

    Attributes:
        lr: Adam learning rate (the paper's spiking Q-learning, 0.001).
        target_update_every: Learner updates between target copies (as ``[neuro]``, 200).
        grad_clip: Gradient-norm clip (PyMARL 10).
        guard: Attach the inhibitory safety guard (off: the guard is one of the hybrid's
            safety layers, and the paper's VDN+SNN has no safety layers).
        buffer_size: Replay capacity in joint steps.
    """

    lr: Annotated[float, Field(gt=0.0, le=10.0)] = 1e-3
    target_update_every: PosInt = 200
    grad_clip: Annotated[float, Field(gt=0.0, le=1e6)] = 10.0
    guard: bool = False
    buffer_size: PosInt = 50_000


class MAPPOConfig(_Section):
    """MAPPO (Yu et al. 2022, "The Surprising Effectiveness of PPO...", MPE hyperparameters).

    Attributes:
        lr: Adam learning rate of actor and critic (7e-4).
        adam_eps: Adam epsilon (1e-5).
        hidden: Hidden width of actor and critic MLPs (64).
        clip: PPO ratio clip epsilon (0.2).
        epochs: PPO epochs per rollout (10).
        minibatches: Minibatches per epoch (1).
        gae_lambda: GAE lambda (0.95).
        entropy_coef: Entropy bonus (0.01).
        value_coef: Value-loss weight (1).
        huber_delta: Huber loss delta of the value loss (10).
        grad_clip: Gradient-norm clip (10).
    """

    lr: Annotated[float, Field(gt=0.0, le=10.0)] = 7e-4
    adam_eps: Annotated[float, Field(gt=0.0, le=1.0)] = 1e-5
    hidden: PosInt = 64
    clip: Annotated[float, Field(gt=0.0, le=1.0)] = 0.2
    epochs: PosInt = 10
    minibatches: PosInt = 1
    gae_lambda: Prob = 0.95
    entropy_coef: Annotated[float, Field(ge=0.0, le=10.0)] = 0.01
    value_coef: Annotated[float, Field(ge=0.0, le=100.0)] = 1.0
    huber_delta: Annotated[float, Field(gt=0.0, le=1e6)] = 10.0
    grad_clip: Annotated[float, Field(gt=0.0, le=1e6)] = 10.0


class MADDPGConfig(_Section):
    """MADDPG (Lowe et al. 2017; hyperparameters of their ``maddpg`` code).

    Attributes:
        actor_lr: Adam learning rate of the actor (0.01).
        critic_lr: Adam learning rate of the critic (0.01).
        hidden: Hidden width of actor and critic MLPs (64).
        tau: Polyak rate of the target networks (0.01).
        gumbel_temperature: Gumbel-softmax temperature (1.0).
        actor_reg: Weight of the squared-logit regulariser on the actor (1e-3).
        grad_clip: Gradient-norm clip (0.5).
        buffer_size: Replay capacity in joint steps (Lowe et al.: 1e6).
    """

    actor_lr: Annotated[float, Field(gt=0.0, le=10.0)] = 1e-2
    critic_lr: Annotated[float, Field(gt=0.0, le=10.0)] = 1e-2
    hidden: PosInt = 64
    tau: Prob = 0.01
    gumbel_temperature: Annotated[float, Field(gt=0.0, le=100.0)] = 1.0
    actor_reg: Annotated[float, Field(ge=0.0, le=100.0)] = 1e-3
    grad_clip: Annotated[float, Field(gt=0.0, le=1e6)] = 0.5
    buffer_size: PosInt = 50_000


class BaselineConfig(_Section):
    """Hyperparameters of the baselines, one table each (``[baselines.qmix]`` ...).

    Shared by every algorithm, from ``[train]``: episodes, gamma, batch_size, epsilon schedule
    (value-based learners) and updates_per_step, so every row of a comparison has the same
    budget. Each table's defaults follow the algorithm's reference; see each class.
    """

    qmix: ValueDecompositionConfig = Field(default_factory=ValueDecompositionConfig)
    vdn: ValueDecompositionConfig = Field(default_factory=ValueDecompositionConfig)
    vdn_snn: VDNSNNConfig = Field(default_factory=VDNSNNConfig)
    mappo: MAPPOConfig = Field(default_factory=MAPPOConfig)
    maddpg: MADDPGConfig = Field(default_factory=MADDPGConfig)


class RunConfig(_Section):
    """A whole run: what to train, where, and how.

    Attributes:
        preset: The preset this config started from.
        algo: Algorithm name (``hybrid``, ``prior``, ``random``, baselines...).
        seed: Master seed: environment, networks, sampling.
        out: Run directory; unset, a run picks a fresh ``runs/ALGO-QUANTUM-NEURO-sSEED-TIME``
            (:func:`qnm_hw.runs.with_run_dir`), so a second run never collides with the first.
    """

    preset: Literal["demo", "paper", "custom"] = "custom"
    algo: Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[a-z0-9][a-z0-9_+-]*$")] = (
        "hybrid"
    )
    seed: Annotated[int, Field(ge=0, le=2**32 - 1)] = 0
    out: str | None = None
    env: EnvConfig = Field(default_factory=EnvConfig)
    quantum: QuantumConfig = Field(default_factory=QuantumConfig)
    neuro: NeuroConfig = Field(default_factory=NeuroConfig)
    train: TrainConfig = Field(default_factory=TrainConfig)
    safety: SafetyConfig = Field(default_factory=SafetyConfig)
    baselines: BaselineConfig = Field(default_factory=BaselineConfig)

    def to_toml(self) -> str:
        """The resolved config as TOML text (loads back to an equal config)."""
        # TOML has no null: an unset ``out`` is left out and loads back unset.
        return tomli_w.dumps(self.model_dump(mode="json", exclude_none=True))


def _merge(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def _parse_toml(text: str, where: str) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{where}: malformed TOML ({err}); fix the syntax") from None
    except RecursionError:
        raise ConfigError(f"{where}: TOML nested too deeply to be a run config") from None


def preset_dict(name: str) -> dict[str, Any]:
    """The raw table of a shipped preset."""
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}")
    text = (resources.files("qnm_hw") / "presets" / f"{name}.toml").read_text(encoding="utf-8")
    return _parse_toml(text, f"preset {name}")


def read_config_file(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a run-config TOML file into a raw table (not yet validated)."""
    path = Path(path)
    try:
        if path.stat().st_size > MAX_CONFIG_BYTES:
            raise ConfigError(f"{path}: config file is larger than 1 MiB; is this the right file?")
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"config file {path} does not exist") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(f"cannot read config file {path}: {err.__class__.__name__}") from None
    return _parse_toml(text, str(path))


def load_config(
    preset: str | None = None,
    config_file: str | os.PathLike[str] | None = None,
    overrides: dict[str, Any] | None = None,
) -> RunConfig:
    """Resolve a run config: preset < config file < overrides, then validate.

    Args:
        preset: ``demo`` or ``paper``; default ``demo`` unless the file names its own preset.
        config_file: A TOML run config; its ``preset`` key, if any, picks the base preset.
        overrides: Nested table of flag values, e.g. ``{"quantum": {"backend": "aer-noisy"}}``.

    Raises:
        ConfigError: one line naming the bad key and what is allowed.
    """
    file_data = read_config_file(config_file) if config_file is not None else {}
    if not isinstance(file_data.get("preset", "custom"), str):
        raise ConfigError(f"{config_file}: preset must be a string")
    base_name = preset or file_data.get("preset")
    if base_name in (None, "custom"):
        base_name = "demo"
    data = _merge(preset_dict(base_name), file_data)
    data = _merge(data, overrides or {})
    data.setdefault("preset", base_name)
    if config_file is not None and "preset" not in file_data and preset is None:
        data["preset"] = "custom" if file_data else base_name
    where = str(config_file) if config_file is not None else f"preset {base_name}"
    return validate_model(RunConfig, data, where)


def save_config(config: RunConfig, path: str | os.PathLike[str]) -> Path:
    """Write the resolved config atomically as TOML."""
    return write_bytes_atomic(path, config.to_toml().encode("utf-8"))
