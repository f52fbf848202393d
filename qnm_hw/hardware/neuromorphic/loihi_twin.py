"""A differentiable, bit-exact torch twin of nengo-loihi 1.1's emulator running our mapping.

:mod:`loihi` maps a :class:`NetworkSpec` onto Loihi (the "bias" input mapping); this module holds
that mapping (:class:`LoihiMapping`: scales, guard fan-out, the chip spec handed to the shared
Nengo builder) and the twin that runs it in torch, the way ``torch-lif`` is Nengo's LIF in torch.

What the twin reproduces, integer for integer (``tests/neuromorphic/test_loihi_twin.py`` counts 0
spike differences against ``loihi-emu`` on random and trained networks with non-zero biases and
offsets):

* **discretisation**: the chip parameters are computed by nengo-loihi's own discretiser
  (``discretize_block`` on blocks built like its builder builds ours): 12-bit ``decay_u`` and
  ``decay_v``, threshold mantissa/exponent, ``vmin``/``vmax``, refractory delay in whole steps
  (``round(tau_ref / dt) + 1``), and the output block's synapse weights (8-bit mantissa, one
  weight exponent per connection, w_scale from the block's largest weight). The library is the
  authority on its own rounding; only the dynamics are transcribed.
* **the bias-input mapping**: per step the host evaluates the input Lowpass and writes
  ``J * b_scale`` (rounded, 12-bit mantissa with exponent) into the hidden compartments' bias,
  the guard's constant current once per decision, and the output's ``bias + gain * Lowpass(c)``
  every step (:func:`host_biases`; the runner writes the same tensors into the emulator);
* **the guard fan-out**: ``R`` identical copies with weight ``w / R``; they spike together, so
  the twin keeps one lane per guard neuron with the integer weight ``R * int(w / R)``. ``R``
  is bounded so that the guard neurons of one action, spiking together, cannot wrap the
  21-bit input (:func:`guard_fanout_limit`): at ``R = 56`` three of them did, and the guard
  excited the action it blocks;
* **the compartment step** (``CompartmentState.update``): ``u <- sign(u) floor(|u| (4095 -
  decay_u) / 4096) + q``, ``v <- sign(v) floor(|v| (4096 - decay_v) / 4096) + u + bias``,
  two's-complement wrap of q (21 bits) and u (23 bits), clip to [vmin, vmax], voltage held at 0
  while refractory, spike when ``v > vth``, a spike's weights arriving the next step.

Training: spikes pass the project's fast-sigmoid surrogate on ``(v - vth) / vth`` (the same
normalised distance to threshold as torch-lif's ``v - 1``); every rounding (weights, biases,
decays) is a straight-through estimator: the forward value is the chip's integer, the gradient
that of the real-valued expression it rounds. Scales (w_scale, b_scale) are constants of each
forward pass, recomputed from the current weights as the chip build would.

All values are integers held in float64 (exact below 2^53; the largest product here is
2^23 * 2^12). Batched over agents (and replay minibatches): every row is one agent.
"""

from __future__ import annotations

import hashlib
import math
import warnings
from dataclasses import dataclass, field

import numpy as np
import torch
from nengo_loihi.block import LoihiBlock, SynapseConfig
from nengo_loihi.builder.discretize import discretize_compartment, discretize_weights

from qnm_hw.core.errors import ConfigError
from qnm_hw.hardware.neuromorphic.dynamics import (
    Dynamics,
    SpikeFn,
    WindowParams,
    WindowResult,
)
from qnm_hw.hardware.neuromorphic.spec import GuardSpec, NetworkSpec

#: nengo-loihi's Model.decode_tau: the default filter of a block no connection filters.
DEFAULT_FILTER_TAU = 0.005
Q_BITS, U_BITS = 21, 23  # nengo_loihi.builder.discretize
BIAS_MAN_MAX, BIAS_MAX = 2**12 - 1, (2**12 - 1) * 2**7
#: Largest integer weight a synapse adds to its target's input: nengo-loihi scales a block's
#: largest weight to 255 and never uses a weight exponent above 0 (``discretize_compartment``).
W_INT_MAX = 255 * SynapseConfig.get_scale(0)
#: Copies per guard neuron at most (the fan-out's upper bound before the accumulator limit).
MAX_FANOUT = 56


def guard_fanout_limit(spec: NetworkSpec) -> int:
    """The most copies per guard neuron whose coincident inhibition cannot wrap the chip's input.

    The guard neurons of one action (obstacle, no-fly, velocity) are driven far above threshold,
    so they spike in the same steps, each of their ``R`` copies adding up to ``W_INT_MAX`` to
    the output's synaptic input ``q`` (21 bits plus sign), which the current ``u`` (23 bits)
    accumulates: a guard neuron spikes at most once per refractory period (``ref`` steps), so
    ``|u| <= |q| / (1 - keep_u^ref)``, and ``u + bias`` must stay within 23 bits as well. Past
    these bounds nengo-loihi wraps the sum ("Overflow in q0") and the guard's inhibition turns
    into excitation of the very action it must block (``tests/hardware/neuromorphic/
    test_loihi_twin.py``). Returns ``R`` with ``n * R * W_INT_MAX`` inside both bounds, ``n``
    the most guard neurons inhibiting one output (at least 1).
    """
    if spec.guard is None:
        return MAX_FANOUT
    n = int(max(1, (np.asarray(spec.guard.w_out) < 0).sum(axis=1).max()))
    ref = int(np.round(spec.tau_ref / spec.dt)) + 1  # nengo-loihi's configure_lif
    decay_u = np.clip(np.round(-math.expm1(-spec.dt / spec.tau_syn) * 4095 - 1), 0, 4095)
    keep = (4095.0 - decay_u) / 4096.0  # the twin's (and the chip's) per-step keep of u
    q_max = min(2.0**Q_BITS - 1, (2.0**U_BITS - 1 - BIAS_MAX) * (1.0 - keep**ref))
    return int(max(1, min(MAX_FANOUT, q_max // (n * W_INT_MAX))))


@dataclass(frozen=True)
class LoihiMapping:
    """How a spec is placed on Loihi with bias inputs (the options that shape it).

    Attributes:
        input_bound: Largest |input| expected; sets the hidden layer's bias scale.
        guard_fanout: Copies per guard neuron; 0 = as many as make the guard weights no larger
            than the hidden -> output weights, at most :func:`guard_fanout_limit` (what the
            chip's input accumulator holds).
        scales: Per-layer largest current (``hidden``, ``guard``) overriding the bound.
        scale_factors: Per-layer multipliers of the computed per-neuron bound.
    """

    input_bound: float = 1.0
    guard_fanout: int = 0
    scales: dict[str, float] = field(default_factory=dict)
    scale_factors: dict[str, float] = field(default_factory=dict)

    def layer_scales(self, spec: NetworkSpec) -> dict[str, np.ndarray]:
        """Largest current each bias-driven neuron can see: ``|gain| |W| bound + |gain c| + |b|``.

        Each population's bias at build time is this bound, so nengo-loihi's discretiser picks
        its bias and threshold scales with headroom for every input in the bound.
        """
        s, eff, bound = spec, spec.effective(), self.input_bound
        j_h = np.abs(eff["gain_hidden"]) * (np.abs(s.w_hidden) @ np.full(s.n_in, bound))
        j_h += np.abs(eff["gain_hidden"] * s.c_hidden) + np.abs(eff["bias_hidden"])
        out = {"hidden": j_h}
        if s.guard is not None:
            g = s.guard
            j_g = np.abs(eff["gain_guard"]) * (np.abs(g.w_in) @ np.full(s.n_in, bound))
            out["guard"] = j_g + np.abs(eff["bias_guard"])
        for k, v in self.scales.items():
            if k in out:
                out[k] = np.full_like(out[k], v)
        for k, f in self.scale_factors.items():
            if k in out:
                out[k] = out[k] * f
        return {k: np.maximum(v, 1.0 + 1e-3) for k, v in out.items()}

    def fanout(self, spec: NetworkSpec) -> int:
        """Copies per guard neuron (1 without a guard).

        Raises:
            ConfigError: A fixed ``guard_fanout`` above :func:`guard_fanout_limit`.
        """
        if spec.guard is None:
            return 1
        limit = guard_fanout_limit(spec)
        if self.guard_fanout:
            if self.guard_fanout > limit:
                raise ConfigError(
                    f"guard_fanout = {self.guard_fanout}: the guard's coincident inhibition "
                    "would overflow Loihi's 21-bit synaptic input and excite what it must "
                    f"block; use at most {limit} for this network (or 0: automatic)"
                )
            return self.guard_fanout
        gain = spec.effective()["gain_out"][:, None]
        w_h = np.abs(gain * spec.w_out).max()
        w_g = np.abs(gain * spec.guard.w_out).max()
        return int(min(limit, max(1, math.ceil(w_g / max(w_h, 1e-12)))))

    def chip_spec(self, spec: NetworkSpec, *, bias_inputs: bool = True) -> NetworkSpec:
        """The spec as placed on the chip, for the shared Nengo builder.

        The guard is fanned out (``R`` copies of each neuron carrying ``w / R``). With bias
        inputs the hidden and guard biases become their layer scales (the runner rewrites them
        with the actual currents) and the synaptic constants ``c`` move into the per-step biases
        (:func:`host_biases`), so the chip network has no input connections at all.
        """
        R = self.fanout(spec)
        guard = None
        if spec.guard is not None:
            g = spec.guard
            guard = GuardSpec(
                np.repeat(g.w_in, R, axis=0),
                np.repeat(g.gain, R),
                np.repeat(g.bias, R),
                np.repeat(g.w_out / R, R, axis=1),
            )
        chip = spec.replace(guard=guard)
        if bias_inputs:
            th = spec.threshold
            scales = self.layer_scales(spec)
            chip.b_hidden = (scales["hidden"] * th).astype(np.float32)
            chip.c_hidden = np.zeros_like(spec.c_hidden)
            chip.c_out = np.zeros_like(spec.c_out)
            if guard is not None:
                guard.bias = (np.repeat(scales["guard"], R) * th).astype(np.float32)
        return chip.validate()


# ---------------------------------------------------------------------------- discretisation
@dataclass
class ChipParams:
    """The integer chip parameters of one agent, lanes fused as hidden, guard, output.

    Attributes:
        decay_u, decay_v, vth, vmin, vmax, ref: ``[N]`` per-lane integers (as float64).
        b_scale: ``[N]`` the bias scale of each lane's block (real current -> chip bias).
        w_int: ``[H + G, O]`` integer weights onto the outputs (guard rows: the R copies summed).
        w_factor: ``(hidden, guard)`` real weight (gain folded) -> chip integer, for the STE.
        fanout: Copies per guard neuron.
    """

    decay_u: torch.Tensor
    decay_v: torch.Tensor
    vth: torch.Tensor
    vmin: torch.Tensor
    vmax: torch.Tensor
    ref: torch.Tensor
    b_scale: torch.Tensor
    w_int: torch.Tensor
    w_factor: tuple[float, float]
    fanout: int


def _compartment(spec: NetworkSpec, bias: np.ndarray, w_max: float, filtered: bool):
    """A block's compartments, configured and discretised by nengo-loihi as for our ensembles.

    Configured as its builder configures one of our ensembles, then ``discretize_compartment``.
    """
    comp = LoihiBlock(len(bias)).compartment
    comp.bias[:] = bias
    comp.configure_lif(
        tau_rc=spec.tau_rc, tau_ref=spec.tau_ref, min_voltage=spec.min_voltage, dt=spec.dt
    )
    comp.configure_default_filter(DEFAULT_FILTER_TAU, dt=spec.dt)
    if filtered:  # a neuron -> neuron connection with the spec's Lowpass targets it
        comp.configure_filter(spec.tau_syn, dt=spec.dt)
    discretize_compartment(comp, w_max)
    return comp


def _synapse(w: np.ndarray, info: dict, dt: float) -> tuple[np.ndarray, float]:
    """Integer weights ``[pre, post]`` of one connection and its real -> integer factor.

    ``discretize_synapse`` (its non-learning branch) on the whole matrix at once: nengo-loihi
    loops over axons, but every operation is elementwise, so the integers are the same.
    """
    w_max, w_exp = info["w_max"], info["w_exp"]
    w_max_i = np.abs(w).max()
    if w_max_i > 1e-16:
        dw_exp = int(np.floor(np.log2(w_max / w_max_i)))
        w_exp2 = max(w_exp - dw_exp, -6)
    else:
        w_exp2 = -6
        dw_exp = w_exp - w_exp2
    # The format Synapse.set_weights gives every dense synapse.
    cfg = SynapseConfig(weight_bits=7, fanout_type=1, n_synapses=63, weight_exp=w_exp2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "Lost n extra bits": the chip's rounding, reproduced
        ints = discretize_weights(cfg, w * info["w_scale"] * 2**dw_exp)
    factor = float(info["w_scale"]) * 2.0**dw_exp * 2.0 ** (w_exp2 + 6) / dt
    return ints.astype(np.float64), factor


def _lanes(comp, n: int, every: int = 1) -> dict[str, np.ndarray]:
    def full(v):
        v = np.asarray(v, dtype=np.float64)
        return np.broadcast_to(v[::every] if v.ndim else v, (n,))

    return {
        "decay_u": full(comp.decay_u),
        "decay_v": full(comp.decay_v),
        "vth": full(comp.vth),
        "vmin": full(comp.vmin),
        "vmax": full(comp.vmax),
        "ref": full(comp.refract_delay),
        "b_scale": full(comp.discretize_info["b_scale"]),
    }


def discretise(spec: NetworkSpec, mapping: LoihiMapping, device: str = "cpu") -> ChipParams:
    """The chip parameters nengo-loihi's discretiser gives ``mapping.chip_spec(spec)``."""
    chip = mapping.chip_spec(spec)
    R = mapping.fanout(spec)
    eff = chip.effective()

    def loihi_weights(transform):  # nengo-loihi: transform / dt, float32, as [pre, post]
        return ((np.asarray(transform, np.float64) * (1.0 / spec.dt)).T).astype(np.float32)

    syns = [loihi_weights(eff["gain_out"][:, None] * chip.w_out)]
    if chip.guard is not None:
        syns.append(loihi_weights(eff["gain_out"][:, None] * chip.guard.w_out))
    w_max = max(np.abs(w).max() for w in syns)
    output = _compartment(spec, eff["bias_out"], w_max, True)
    info = output.discretize_info
    w_h, f_h = _synapse(syns[0], info, spec.dt)
    rows, f_g = [w_h], 0.0
    lanes = [_lanes(_compartment(spec, eff["bias_hidden"], 0, False), spec.n_hidden)]
    if chip.guard is not None:
        # One lane per guard neuron: its R copies get the same bias and spike together.
        guard = _compartment(spec, eff["bias_guard"], 0, False)
        lanes.append(_lanes(guard, spec.n_guard, R))
        w_g, f_g = _synapse(syns[1], info, spec.dt)
        rows.append(w_g.reshape(spec.n_guard, R, -1).sum(axis=1))
        f_g *= R
    lanes.append(_lanes(output, spec.n_out))
    t = lambda a: torch.as_tensor(np.ascontiguousarray(a), dtype=torch.float64, device=device)  # noqa: E731
    fused = {k: t(np.concatenate([ln[k] for ln in lanes])) for k in lanes[0]}
    return ChipParams(**fused, w_int=t(np.concatenate(rows)), w_factor=(f_h, f_g), fanout=R)


# ---------------------------------------------------------------------------- integer ops
class _Exact(torch.autograd.Function):
    """Straight-through: forward the chip's exact value, backward the real expression's grad."""

    @staticmethod
    def forward(ctx, real: torch.Tensor, exact: torch.Tensor) -> torch.Tensor:  # noqa: D102
        return exact.clone()

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> tuple[torch.Tensor, None]:  # noqa: D102
        return grad, None


def straight_through(real: torch.Tensor, exact: torch.Tensor) -> torch.Tensor:
    """``exact`` forward, d/d``real`` backward (no-op outside autograd)."""
    if real.requires_grad and torch.is_grad_enabled():
        return _Exact.apply(real, exact.detach())
    return exact


def quantise_bias(values: torch.Tensor) -> torch.Tensor:
    """Real chip bias (current times b_scale) -> Loihi's integer bias (12-bit mantissa, exp).

    ``round``, clip to the largest bias, then round to the mantissa of the smallest exponent
    that holds it (``bias_to_manexp``). STE gradient: identity.
    """
    v = torch.clamp(torch.round(values.detach()), -BIAS_MAX, BIAS_MAX)
    r = torch.clamp(v.abs() / BIAS_MAN_MAX, min=1.0)
    step = torch.exp2(torch.ceil(torch.log2(r)))
    return straight_through(values, torch.round(v / step) * step)


def _decay(x: torch.Tensor, keep: torch.Tensor) -> torch.Tensor:
    """``sign(x) floor(|x| keep / 4096)`` (nengo_loihi ``decay_int``), STE gradient keep/4096.

    Computed as ``trunc(x * (keep / 4096))``: the same integer (truncation is the sign-wise
    floor) and exact in float64 (``keep / 4096`` is dyadic, the product below 2^53).
    """
    real = x * (keep / 4096.0)
    return straight_through(real, torch.trunc(real.detach())) if x.requires_grad else real.trunc()


def _wrap(x: torch.Tensor, bits: int) -> torch.Tensor:
    """Two's-complement overflow to ``bits`` bits plus sign (``overflow_signed``)."""
    half = float(2**bits)
    exact = torch.remainder(x.detach() + half, 2.0 * half) - half
    return straight_through(x, exact) if x.requires_grad else exact


# ---------------------------------------------------------------------------- the window
def lowpass_gains(spec: NetworkSpec) -> torch.Tensor:
    """``[T]``: the input Lowpass from rest seen by the neurons in each step, per unit input.

    ``1 - a^t`` by the zero-order-hold recurrence ``c <- a c + (1 - a)``, ``c_0 = 0``: the
    neurons of step t see the synapse state after t updates (Nengo's synapse-after-neuron order).
    """
    a = math.exp(-spec.dt / spec.tau_syn)
    c, out = 0.0, []
    for _ in range(spec.steps):
        out.append(c)
        c = a * c + (1 - a)
    return torch.tensor(out, dtype=torch.float64)


def host_biases(
    p: WindowParams, x: torch.Tensor, b_scale: torch.Tensor, spec: NetworkSpec
) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor]:
    """The integer biases the host writes: hidden ``[T, B, H]``, guard ``[B, G]``, output.

    Hidden: ``J_t = gain * I_t + bias`` with ``I_t = (1 - a^t) (W x + c)`` the input Lowpass
    from rest (:func:`lowpass_gains`); guard (constant): ``gain (W_g x) + bias``; output
    (``[T, 1, O]``): ``bias + gain (1 - a^t) c_out``. Each times its block's ``b_scale``
    (``[N]``, lanes fused hidden, guard, output), quantised (:func:`quantise_bias`). The runner
    writes exactly these integers into the emulator.
    """
    n_h, n_o = p.w_h.shape[0], p.w_o.shape[0]
    k = lowpass_gains(spec).to(x.device)[:, None, None]
    u = x @ p.w_h.T + p.c_h
    hid = quantise_bias((p.gain_h * (k * u) + p.bias_h) * b_scale[:n_h])
    out = quantise_bias((p.bias_o + p.gain_o * (k * p.c_o)) * b_scale[-n_o:])
    guard = None
    if p.w_gi is not None:
        j_g = p.gain_g * (x @ p.w_gi.T) + p.bias_g
        guard = quantise_bias(j_g * b_scale[n_h:-n_o])
    return hid, guard, out


def chip_weights(p: WindowParams, chip: ChipParams) -> torch.Tensor:
    """The integer weights ``[H + G, O]`` onto the outputs, straight-through to ``p.w_o``."""
    f_h, f_g = chip.w_factor
    real = (p.gain_o[:, None] * p.w_o).T * f_h
    if p.w_go is not None:
        real = torch.cat([real, (p.gain_o[:, None] * p.w_go).T.detach() * f_g])
    return straight_through(real, chip.w_int)


def chip_window(
    p: WindowParams,
    x: torch.Tensor,
    chip: ChipParams,
    spec: NetworkSpec,
    *,
    spike_fn: SpikeFn | None = None,
    record: bool = False,
) -> WindowResult:
    """One decision window from rest on the chip, for a batch ``x [B, I]`` (float64).

    Lanes are fused (hidden, guard, output) so each step is one matmul and one pass of
    elementwise ops. Hidden and guard compartments have no synapse (their input is the bias,
    at most BIAS_MAX, below U's 23 bits), so only the output lanes carry a current and wrap.
    """
    B = x.shape[0]
    n_h, n_o, N = p.w_h.shape[0], p.w_o.shape[0], chip.vth.shape[0]
    n_pre = N - n_o
    bias_h, bias_g, bias_o = host_biases(p, x, chip.b_scale, spec)
    W = chip_weights(p, chip)
    keep_u = 4095.0 - chip.decay_u[n_pre:]
    keep_v = 4096.0 - chip.decay_v
    v = torch.zeros(B, N, dtype=x.dtype, device=x.device)
    ref = torch.zeros_like(v)
    cur = torch.zeros(B, n_o, dtype=x.dtype, device=x.device)
    pre = torch.zeros(B, n_pre, dtype=x.dtype, device=x.device)  # last step's H + G spikes
    counts = torch.zeros_like(v)
    zero = torch.zeros((), dtype=x.dtype, device=x.device)
    raster = [] if record else None
    for t in range(spec.steps):
        cur = _wrap(_decay(cur, keep_u) + _wrap(pre @ W, Q_BITS), U_BITS)
        drive = [bias_h[t]] + ([bias_g] if bias_g is not None else [])
        drive.append(_wrap(cur + bias_o[t], U_BITS))
        v = _decay(v, keep_v) + torch.cat(drive, dim=1)
        v = torch.where(ref > 0, zero, torch.clamp(v, chip.vmin, chip.vmax))
        spiked = v.detach() > chip.vth
        s = spiked.to(v.dtype) if spike_fn is None else spike_fn((v - chip.vth) / chip.vth)
        v = torch.where(spiked, zero, v)
        ref = torch.clamp(torch.where(spiked, chip.ref, ref) - 1.0, min=0.0)
        counts = counts + s
        pre = s[:, :n_pre]
        if record:
            raster.append(spiked[:, :n_h])
    return WindowResult(
        out_counts=counts[:, n_pre:],
        hidden_counts=counts[:, :n_h],
        guard_counts=counts[:, n_h:n_pre] if bias_g is not None else None,
        hidden_raster=torch.stack(raster, dim=1) if record else None,
    )


def _spec_of(p: WindowParams, spec: NetworkSpec) -> NetworkSpec:
    """The spec of the current (threshold-folded) window parameters, for the discretiser."""
    d = lambda t: t.detach().cpu().numpy().astype(np.float32)  # noqa: E731
    th = spec.threshold
    guard = None
    if p.w_gi is not None:
        guard = GuardSpec(d(p.w_gi), d(p.gain_g * th), d(p.bias_g * th), d(p.w_go))
    return spec.replace(
        w_hidden=d(p.w_h),
        b_hidden=d(p.bias_h * th),
        gain_hidden=d(p.gain_h * th),
        w_out=d(p.w_o),
        b_out=d(p.bias_o * th),
        gain_out=d(p.gain_o * th),
        c_hidden=d(p.c_h),
        c_out=d(p.c_o),
        guard=guard,
    )


class LoihiTwin(Dynamics):
    """The Loihi emulator's dynamics under :class:`LoihiMapping`, differentiable."""

    name = "loihi"

    def __init__(self, mapping: LoihiMapping) -> None:
        self.mapping = mapping
        self._cache: tuple[bytes, ChipParams] | None = None

    def refractory_choices(self, spec: NetworkSpec) -> tuple[float, ...]:
        """The spec's refractory period and the one a whole step shorter.

        Nengo's LIF spikes at a sub-step time and is dead for exactly ``tau_ref`` after it, a
        period of ``tau_ref + tau_rc log(1 + 1/(J - 1))``; the chip spikes at the end of a step
        and holds the voltage for ``round(tau_ref / dt)`` whole steps (refractory delay one
        more, nengo-loihi's ``configure_lif``), a period of ``ceil(period / dt)`` steps
        (nengo-loihi's own rate model of its LIF, ``nengo_loihi.neurons.loihi_lif_rates``): up
        to one step longer than Nengo's, so neurons near their maximum rate lose spikes. A
        refractory period one step shorter gives ``ceil(period / dt) - 1`` steps instead, up to
        one step shorter. Which of the two reproduces a network's decisions better depends on
        its rates; a port chooses on calibration decisions
        (:func:`qnm_hw.spiking.learner.choose_refractory`). Measured on the demo's nengo-cpu policy
        (48 calibration episodes, 9600 decisions): 0.929 agreement at 2 ms (delay 3), 0.936 at
        1 ms (delay 2).
        """
        k = int(np.round(spec.tau_ref / spec.dt))
        return (spec.tau_ref,) + ((float((k - 1) * spec.dt),) if k >= 1 else ())

    def _chip(self, p: WindowParams, spec: NetworkSpec, device: str) -> ChipParams:
        """The discretised parameters, as the chip build would compute them.

        Reused while the weights are unchanged and no gradient is wanted (deciding), recomputed
        otherwise (training: new weights every step).
        """
        if torch.is_grad_enabled() and any(
            v is not None and v.requires_grad for v in vars(p).values()
        ):
            return discretise(_spec_of(p, spec), self.mapping, device=device)
        h = hashlib.blake2b(digest_size=16)
        for v in vars(p).values():
            if v is not None:
                h.update(v.detach().cpu().numpy().tobytes())
        h.update(
            repr((spec.tau_rc, spec.tau_ref, spec.tau_syn, spec.dt, spec.min_voltage)).encode()
        )
        key = h.digest()
        if self._cache is None or self._cache[0] != key:
            self._cache = (key, discretise(_spec_of(p, spec), self.mapping, device=device))
        return self._cache[1]

    def window(
        self,
        p: WindowParams,
        x: torch.Tensor,
        spec: NetworkSpec,
        *,
        spike_fn: SpikeFn | None = None,
        record: bool = False,
    ) -> WindowResult:
        """Discretise the current parameters (as the chip build would), then run the chip."""
        p64 = WindowParams(
            **{k: None if v is None else v.to(torch.float64) for k, v in vars(p).items()}
        )
        chip = self._chip(p64, spec, str(x.device))
        r = chip_window(p64, x.to(torch.float64), chip, spec, spike_fn=spike_fn, record=record)
        cast = lambda t: None if t is None else t.to(x.dtype)  # noqa: E731
        return WindowResult(
            cast(r.out_counts), cast(r.hidden_counts), cast(r.guard_counts), r.hidden_raster
        )
