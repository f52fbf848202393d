"""One description of the spiking Q-network that every neuromorphic backend runs.

The network of one agent (all agents share it; every backend runs ``n_agents`` copies at once):

* **hidden** — ``n_hidden`` LIF neurons (default 128). Input encoding is *current injection*: the
  normalised input vector ``x`` is held constant over the decision window and enters through the
  synapse, ``I_h = Lowpass(tau_syn)[W_h x + c_h]``, and the neuron current is
  ``J_h = gain_h * I_h + bias_h``. Current injection rather than rate coding, because a rate code
  needs many more steps for the same precision, adds encoder noise (what sank a naive Loihi
  mapping), and a constant current is what a Loihi compartment's bias represents exactly.
* **guard** — the safety guard (:class:`GuardSpec`): LIF neurons driven *directly* (no synapse,
  so that they fire from the first step) by the proximity and velocity inputs; each inhibits the
  output neuron of one unsafe action.
* **output** — ``n_out`` LIF neurons (default 9 motor actions) with
  ``J_o = gain_o * Lowpass(tau_syn)[W_o s_h + W_g s_g + c_o] + bias_o``, where ``s`` are spike
  trains of unit area (``1/dt`` per spike, as Nengo emits them).
* **decoding (population-coded readout)** — each action owns a group of ``population``
  consecutive output neurons (neuron ``j`` votes for action ``j // population``), and
  Q-values are an affine map of the group spike counts over the window,
  ``Q_a = decode_scale * sum_{j in group a} counts_j + decode_offset``, with one positive scale
  and one offset shared by all actions: Q is then monotone in the counts, so an action whose
  neurons the guard silences can never be the argmax (ties go to the lowest index, ``hover``,
  which is never guarded). Why groups: with the paper's refractory period (2 ms) a single LIF
  neuron fires at most ~7 times in a 20 ms window, so one neuron per action gives Q only ~7
  levels and ties decide many actions (measured: ``bench/readout_resolution.py``). A group of
  heterogeneous neurons (different biases) multiplies the levels by the group size and
  smooths the count into a graded function of the drive: population coding of spiking
  outputs, as in PopSAN (Tang et al. 2020, "Deep Reinforcement Learning with
  Population-Coded Spiking Neural Network for Continuous Control", CoRL). The readout is a
  function of the output spike counts only, which every backend returns and the NIR export
  carries; the alternative of reading the output membrane potential as Q (DSQN, Chen et al.
  2022, "Deep Reinforcement Learning with Spiking Q-learning") would need a voltage probe that
  not every backend (the Loihi chip) offers per decision.
* **dueling readout** (``value_group=True``, the hybrid's default at the paper preset) — one more
  group of ``population`` neurons after the action groups encodes the state value, and
  ``Q_a = decode_scale * (A_a - mean_b A_b) + value_scale * V + decode_offset`` with ``A_a`` the
  action groups' counts and ``V`` the value group's (the dueling architecture, Wang et al. 2016,
  "Dueling Network Architectures for Deep Reinforcement Learning", ICML). Why: Q in this forest
  is mostly the state's value (trained single-scale readout, paper preset seed 0: Q from 0.6 to
  57, best-minus-median only 3.9), so with one scale every action group spiked at the value's
  level and the actions differed by ~1.3 spikes (33% ties, the failover's cause). With the value
  in its own group the action groups only carry advantages, at a fixed fine ``decode_scale``
  (Q per spike), so a Q difference spans many spikes. The decision is still the argmax of the
  action groups' counts (the value and the centring shift every action alike), so every backend
  and any NIR reader decides from the same counts, and a guard-silenced action still loses.

Dynamics are Nengo's exactly (``nengo.neurons.LIF.step``: zero-order-hold voltage update,
refractory period with partial-step re-entry, voltage floor ``min_voltage``, reset to 0; a
threshold other than 1 is handled by dividing gain and bias by it), with the Lowpass synapse
discretised by zero-order hold and applied *after* the neurons in each step (Nengo builds the
synapse with ``mode="update"``, so a current computed in step ``t`` drives the neurons in step
``t + 1``). ``tau_rc = 0.02 s`` is Nengo's default. Every decision starts from rest: voltages,
refractory timers and synaptic currents are 0 (Nengo's default initial voltage, Uniform(0, 1), has
no Loihi counterpart and would make backends disagree), so decisions are independent and a
decision is a pure function of the input. The window is ``steps`` steps of ``dt`` (default
20 x 1 ms = 20 ms).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from qnm_hw.core.errors import ValidationError

#: Bump when the meaning of a field changes; stored in exported NIR files.
SPEC_FORMAT_VERSION = 2  # 2: population-coded readout (metadata "population")
#: Limits checked by :meth:`NetworkSpec.validate` (and so by the NIR importer).
MAX_NEURONS = 1 << 16
MAX_INPUTS = 1 << 16
MAX_STEPS = 100_000


def _f32(a: Any, shape: tuple[int, ...], name: str) -> np.ndarray:
    arr = np.asarray(a, dtype=np.float32)
    if arr.shape != shape:
        raise ValidationError(f"{name} has shape {arr.shape}, expected {shape}; fix the array")
    if not np.all(np.isfinite(arr)):
        raise ValidationError(f"{name} contains NaN or infinite values; use finite weights")
    return arr


@dataclass
class GuardSpec:
    """The inhibitory safety guard: a small LIF population driven directly by the inputs.

    Guard neuron ``g`` gets the constant current ``J_g = gain[g] * (w_in[g] @ x) + bias[g]``
    (no synapse: it must act from the first step) and inhibits output neuron ``target[g]``
    through ``w_out[target[g], g] < 0`` (the output layer's synapse).

    Attributes:
        w_in: ``[n_guard, n_in]`` input weights (which inputs drive which guard neuron).
        gain: ``[n_guard]`` gains.
        bias: ``[n_guard]`` bias currents (set so a neuron fires only above its threshold).
        w_out: ``[n_out, n_guard]`` inhibitory weights onto the output neurons (<= 0).
        labels: One label per guard neuron, e.g. ``"obstacle:x+"`` (documentation only).
    """

    w_in: np.ndarray
    gain: np.ndarray
    bias: np.ndarray
    w_out: np.ndarray
    labels: tuple[str, ...] = ()

    @property
    def n_guard(self) -> int:
        """Number of guard neurons."""
        return int(self.w_in.shape[0])

    def inhibits(self) -> np.ndarray:
        """Which output neurons each guard neuron inhibits: bool ``[n_out, n_guard]``."""
        return np.asarray(self.w_out) < 0

    def copy(self) -> GuardSpec:
        """A deep copy."""
        return GuardSpec(
            self.w_in.copy(), self.gain.copy(), self.bias.copy(), self.w_out.copy(), self.labels
        )


def guard_inhibition(
    w_out: np.ndarray,
    b_out: np.ndarray,
    gain_out: np.ndarray,
    c_out: np.ndarray,
    inhibits: np.ndarray,
    *,
    threshold: float,
    max_rate: float,
    margin: float,
) -> np.ndarray:
    """Guard -> output weights ``[n_out, n_guard]`` that overpower the output layer.

    For output ``k``: ``-margin * (S_k + (max(c_k, 0) + max(bias_k - 1, 0) / gain_k) / r_max)``
    with ``S_k`` the sum of positive weights into ``k`` (bias and gain divided by the
    threshold), wherever ``inhibits[k, g]`` (:meth:`GuardSpec.inhibits`). Shared by
    :meth:`NetworkSpec.with_guard` and the learner.
    """
    gain_o = np.abs(np.asarray(gain_out, dtype=np.float64)) / threshold
    bias_o = np.asarray(b_out, dtype=np.float64) / threshold
    need = np.clip(np.asarray(w_out, dtype=np.float64), 0, None).sum(axis=1)
    need += (np.clip(c_out, 0, None) + np.clip(bias_o - 1.0, 0, None) / gain_o) / max_rate
    need = margin * np.maximum(need, 1e-3)
    mask = np.asarray(inhibits, dtype=bool)
    return np.where(mask, -need[:, None], 0.0).astype(np.float32)


@dataclass
class NetworkSpec:
    """Weights, neuron parameters and timing of the spiking Q-network (see module docstring).

    Attributes:
        w_hidden: ``[n_hidden, n_in]`` input -> hidden weights.
        b_hidden: ``[n_hidden]`` hidden bias currents (unfiltered; NIR ``v_leak``).
        gain_hidden: ``[n_hidden]`` hidden gains (NIR ``r``).
        w_out: ``[n_out, n_hidden]`` hidden -> output weights.
        b_out: ``[n_out]`` output bias currents.
        gain_out: ``[n_out]`` output gains.
        c_hidden: ``[n_hidden]`` constant added to the hidden synaptic input (NIR Affine bias;
            0 for networks made here).
        c_out: ``[n_out]`` same for the output layer.
        guard: The safety guard, or None.
        tau_rc: Membrane time constant, s (Nengo default 0.02).
        tau_ref: Absolute refractory period, s (paper: 2 ms).
        tau_syn: Synaptic time constant, s (paper: 10 ms).
        threshold: Spike threshold (paper: 1.0).
        min_voltage: Voltage floor (Nengo default 0; ``-inf`` for none).
        dt: Time step, s.
        steps: Steps per decision.
        decode_scale: Q per output spike (> 0).
        decode_offset: Q of zero spikes.
        dynamics: The dynamics the network was trained through (``nengo-lif``: Nengo's LIF;
            ``loihi``: the Loihi emulator's twin; ``nir-cubalif``: NIR's own CubaLIF), stated in
            every NIR file and bundle. Backends run their own dynamics; this says which one the
            network's decisions were made for.
        metadata: Free-form annotations.
        population: Output neurons per readout group (``n_out = groups * population``); the
            readout sums each group (see the module docstring).
        value_group: Dueling readout: the last group encodes the state value (then
            ``decode_scale`` is Q per advantage spike and ``value_scale`` Q per value spike).
        value_scale: Q per value-group spike (dueling readout only; > 0).
    """

    w_hidden: np.ndarray
    b_hidden: np.ndarray
    gain_hidden: np.ndarray
    w_out: np.ndarray
    b_out: np.ndarray
    gain_out: np.ndarray
    c_hidden: np.ndarray | None = None
    c_out: np.ndarray | None = None
    guard: GuardSpec | None = None
    tau_rc: float = 0.02
    tau_ref: float = 0.002
    tau_syn: float = 0.01
    threshold: float = 1.0
    min_voltage: float = 0.0
    dt: float = 0.001
    steps: int = 20
    decode_scale: float = 1.0
    decode_offset: float = 0.0
    dynamics: str = "nengo-lif"
    population: int = 1
    value_group: bool = False
    value_scale: float = 1.0
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.c_hidden is None:
            self.c_hidden = np.zeros(np.shape(self.w_hidden)[0], dtype=np.float32)
        if self.c_out is None:
            self.c_out = np.zeros(np.shape(self.w_out)[0], dtype=np.float32)

    # ----------------------------------------------------------------------------- shape
    @property
    def n_in(self) -> int:
        """Input width."""
        return int(self.w_hidden.shape[1])

    @property
    def n_hidden(self) -> int:
        """Hidden layer size."""
        return int(self.w_hidden.shape[0])

    @property
    def n_out(self) -> int:
        """Output layer size (actions)."""
        return int(self.w_out.shape[0])

    @property
    def n_actions(self) -> int:
        """Actions: the readout groups (``n_out // population``) less the value group."""
        return int(self.w_out.shape[0]) // int(self.population) - int(bool(self.value_group))

    @property
    def n_guard(self) -> int:
        """Guard population size (0 without a guard)."""
        return 0 if self.guard is None else self.guard.n_guard

    @property
    def window_s(self) -> float:
        """Decision window, s."""
        return self.steps * self.dt

    # ----------------------------------------------------------------------------- build
    @classmethod
    def random(
        cls,
        n_in: int,
        n_hidden: int,
        n_out: int,
        seed: int = 0,
        *,
        guard: GuardSpec | None = None,
        population: int = 1,
        value_group: bool = False,
        **params: Any,
    ) -> NetworkSpec:
        """A random network whose neurons fire at useful rates for inputs in [-1, 1].

        Args:
            n_in: Input width.
            n_hidden: Hidden layer size.
            n_out: Actions; the output layer has ``n_out * population`` neurons, whose
                biases spread over the same range so that each group's count is graded.
            seed: RNG seed.
            guard: A guard to attach (:meth:`with_guard` sizes its inhibition); None = none.
                With ``population > 1`` its ``w_out`` has a row per output neuron.
            population: Output neurons per action.
            value_group: Add the dueling readout's value group (``population`` more neurons).
            **params: Other fields (tau_rc, dt, steps, ...).
        """
        rng = np.random.default_rng(seed)
        f = np.float32
        n_out = (n_out + int(value_group)) * population
        spec = cls(
            w_hidden=rng.normal(0.0, 1.0 / math.sqrt(max(n_in, 1)), (n_hidden, n_in)).astype(f),
            b_hidden=rng.uniform(0.5, 1.5, n_hidden).astype(f),
            gain_hidden=rng.uniform(2.0, 6.0, n_hidden).astype(f),
            w_out=rng.normal(0.0, 0.6 / math.sqrt(n_hidden), (n_out, n_hidden)).astype(f),
            b_out=rng.uniform(0.6, 1.2, n_out).astype(f),
            gain_out=np.full(n_out, 1.0, dtype=f),
            population=population,
            value_group=value_group,
            **params,
        )
        return spec.with_guard(guard) if guard is not None else spec

    def replace(self, **changes: Any) -> NetworkSpec:
        """A copy with some fields replaced (arrays are copied, never shared)."""
        spec = dataclasses.replace(self, **changes)
        for name in ("w_hidden", "b_hidden", "gain_hidden", "w_out", "b_out", "gain_out"):
            setattr(spec, name, np.array(getattr(spec, name), dtype=np.float32))
        spec.c_hidden = np.array(spec.c_hidden, dtype=np.float32)
        spec.c_out = np.array(spec.c_out, dtype=np.float32)
        spec.guard = None if spec.guard is None else spec.guard.copy()
        spec.metadata = dict(spec.metadata)
        return spec

    def max_rate(self) -> float:
        """Upper bound on any neuron's rate, Hz (one spike per refractory period or step)."""
        return 1.0 / max(self.tau_ref, self.dt)

    def with_guard(self, guard: GuardSpec | None, margin: float = 4.0) -> NetworkSpec:
        """A copy with ``guard`` attached, its inhibition sized to overpower the output layer.

        For each guarded output ``k`` the inhibitory weight of every guard neuron targeting it is
        ``margin * (S_k + (max(c_k, 0) + max(bias_k - 1, 0) / gain_k) / r_max)``, where ``S_k``
        is the sum of the positive weights into ``k`` and ``r_max`` the maximum firing rate: one
        active guard neuron at ``1/margin`` of the maximum rate then outweighs every excitatory
        input at the maximum rate plus the bias, so the output neuron cannot reach threshold.
        Call it again after the output weights change (the learner does, in ``to_spec``).
        """
        spec = self.replace(guard=None)
        if guard is None:
            return spec
        g = guard.copy()
        if g.w_out.shape != (self.n_out, g.n_guard) or g.w_in.shape[1] != self.n_in:
            raise ValidationError(
                f"guard shapes w_in {g.w_in.shape}, w_out {g.w_out.shape} do not fit a network "
                f"with n_in={self.n_in}, n_out={self.n_out}"
            )
        g.w_out = guard_inhibition(
            self.w_out,
            self.b_out,
            self.gain_out,
            self.c_out,
            g.inhibits(),
            threshold=self.threshold,
            max_rate=self.max_rate(),
            margin=margin,
        )
        spec.guard = g
        return spec

    # ----------------------------------------------------------------------------- derived
    def effective(self) -> dict[str, np.ndarray]:
        """Per-population gain and bias with the threshold folded in (``J / threshold``).

        Nengo's LIF has its threshold fixed at 1; dividing the current by ``threshold`` gives the
        same spike times for any threshold. Every backend uses these arrays.
        """
        th = float(self.threshold)
        out = {
            "gain_hidden": self.gain_hidden.astype(np.float64) / th,
            "bias_hidden": self.b_hidden.astype(np.float64) / th,
            "gain_out": self.gain_out.astype(np.float64) / th,
            "bias_out": self.b_out.astype(np.float64) / th,
        }
        if self.guard is not None:
            out["gain_guard"] = self.guard.gain.astype(np.float64) / th
            out["bias_guard"] = self.guard.bias.astype(np.float64) / th
        return out

    def group_counts(self, counts: np.ndarray) -> np.ndarray:
        """Spike counts per readout group ``[n, groups]`` (actions, then the value group)."""
        c = np.asarray(counts)
        return c.reshape(c.shape[0], -1, int(self.population)).sum(axis=2)

    def action_counts(self, counts: np.ndarray) -> np.ndarray:
        """Spike counts per action ``[n, n_actions]``: each action group's sum."""
        return self.group_counts(counts)[:, : self.n_actions]

    def decode(self, counts: np.ndarray) -> np.ndarray:
        """Q-values ``[n, n_actions]`` from output spike counts ``[n, n_out]``."""
        grouped = self.group_counts(np.asarray(counts, dtype=np.float32))
        adv = grouped[:, : self.n_actions]
        if not self.value_group:
            return (self.decode_scale * adv + self.decode_offset).astype(np.float32)
        centred = adv - adv.mean(axis=1, keepdims=True)
        value = grouped[:, self.n_actions : self.n_actions + 1]
        q = self.decode_scale * centred + self.value_scale * value + self.decode_offset
        return q.astype(np.float32)

    # ----------------------------------------------------------------------------- checks
    def validate(self) -> NetworkSpec:
        """Check shapes, finiteness and ranges; coerce arrays to float32. Returns self.

        Raises:
            ValidationError: with what is wrong and how to fix it.
        """
        if self.w_hidden.ndim != 2 or self.w_out.ndim != 2:
            raise ValidationError("w_hidden and w_out must be 2-D weight matrices")
        n_h, n_in = self.w_hidden.shape
        n_out = self.w_out.shape[0]
        if not (1 <= n_in <= MAX_INPUTS and 1 <= n_h <= MAX_NEURONS and 1 <= n_out <= MAX_NEURONS):
            raise ValidationError(
                f"layer sizes n_in={n_in}, n_hidden={n_h}, n_out={n_out} out of range "
                f"(1..{MAX_NEURONS})"
            )
        self.w_hidden = _f32(self.w_hidden, (n_h, n_in), "w_hidden")
        self.b_hidden = _f32(self.b_hidden, (n_h,), "b_hidden")
        self.gain_hidden = _f32(self.gain_hidden, (n_h,), "gain_hidden")
        self.w_out = _f32(self.w_out, (n_out, n_h), "w_out")
        self.b_out = _f32(self.b_out, (n_out,), "b_out")
        self.gain_out = _f32(self.gain_out, (n_out,), "gain_out")
        self.c_hidden = _f32(self.c_hidden, (n_h,), "c_hidden")
        self.c_out = _f32(self.c_out, (n_out,), "c_out")
        if not (isinstance(self.population, int | np.integer) and self.population >= 1):
            raise ValidationError(f"population must be an integer >= 1, got {self.population!r}")
        self.population = int(self.population)
        if n_out % self.population:
            raise ValidationError(
                f"n_out={n_out} output neurons do not split into groups of population="
                f"{self.population}; use n_out = n_actions * population"
            )
        self.value_group = bool(self.value_group)
        if self.n_actions < 1:
            raise ValidationError(
                "a dueling readout needs at least one action group besides the value group"
            )
        if self.guard is not None:
            g = self.guard
            n_g = np.shape(g.w_in)[0] if np.ndim(g.w_in) == 2 else -1
            if not 1 <= n_g <= MAX_NEURONS:
                raise ValidationError("guard.w_in must be a [n_guard, n_in] matrix, n_guard >= 1")
            g.w_in = _f32(g.w_in, (n_g, n_in), "guard.w_in")
            g.gain = _f32(g.gain, (n_g,), "guard.gain")
            g.bias = _f32(g.bias, (n_g,), "guard.bias")
            g.w_out = _f32(g.w_out, (n_out, n_g), "guard.w_out")
            if np.any(g.w_out > 0):
                raise ValidationError("guard.w_out must be inhibitory (<= 0 everywhere)")
            if g.labels and len(g.labels) != n_g:
                raise ValidationError(f"guard has {len(g.labels)} labels for {n_g} neurons")
        for name in ("tau_rc", "tau_syn", "dt", "threshold", "decode_scale", "value_scale"):
            value = float(getattr(self, name))
            if not (math.isfinite(value) and value > 0):
                raise ValidationError(f"{name} must be a positive finite number, got {value}")
        for name in ("tau_ref", "decode_offset"):
            if not math.isfinite(float(getattr(self, name))):
                raise ValidationError(f"{name} must be finite")
        if self.tau_ref < 0:
            raise ValidationError(f"tau_ref must be >= 0, got {self.tau_ref}")
        if not (self.min_voltage <= 0 and not math.isnan(self.min_voltage)):
            raise ValidationError(f"min_voltage must be <= 0 (or -inf), got {self.min_voltage}")
        if not (isinstance(self.steps, int | np.integer) and 1 <= self.steps <= MAX_STEPS):
            raise ValidationError(f"steps must be an integer in 1..{MAX_STEPS}, got {self.steps}")
        self.steps = int(self.steps)
        if not (isinstance(self.dynamics, str) and 0 < len(self.dynamics) <= 64):
            raise ValidationError("dynamics must name the network's dynamics, e.g. 'nengo-lif'")
        if np.any(self.gain_hidden <= 0) or np.any(self.gain_out <= 0):
            raise ValidationError("gains must be > 0 (a neuron with gain <= 0 ignores its input)")
        return self

    def check_inputs(self, inputs: Any, n_agents: int | None = None) -> np.ndarray:
        """Coerce a batch of inputs to float32 ``[n_agents, n_in]``, or raise ValidationError."""
        try:
            x = np.asarray(inputs, dtype=np.float32)
        except (TypeError, ValueError):
            raise ValidationError("inputs must be a numeric array [n_agents, n_in]") from None
        if x.ndim != 2 or x.shape[1] != self.n_in:
            raise ValidationError(f"inputs have shape {x.shape}, expected [n_agents, {self.n_in}]")
        if n_agents is not None and x.shape[0] != n_agents:
            raise ValidationError(
                f"inputs have {x.shape[0]} rows but the runner was built for {n_agents} agents"
            )
        if not np.all(np.isfinite(x)):
            raise ValidationError("inputs contain NaN or infinite values; check the observations")
        return x

    # ----------------------------------------------------------------------------- files
