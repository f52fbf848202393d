"""The LIF step and the decision window in torch, shared by the torch-lif runner and the learner.

The step is ``nengo.neurons.LIF.step`` transcribed operation for operation (zero-order-hold
voltage update over the part of the step outside the refractory period, spike when ``v > 1``,
spike time by solving for the threshold crossing, refractory timer ``tau_ref + t_spike``, floor
``min_voltage``, reset to 0). The window follows Nengo's operator order: all neurons step on the
synaptic currents left by the previous step, then the Lowpass synapses (zero-order hold,
``a = exp(-dt/tau_syn)``) take in this step's inputs and spikes. With the same dt and float64
this reproduces Nengo's spike trains exactly (see tests/hardware/neuromorphic/test_equivalence.py).

For training the spike nonlinearity is :class:`FastSigmoidSpike`: Heaviside forward, the fast
sigmoid derivative ``1 / (1 + alpha |v - 1|)^2`` backward. Reset and refractory bookkeeping carry
no gradient (they are masks and timers), as is usual for surrogate-gradient BPTT.
"""

from __future__ import annotations

import abc
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, ClassVar

import torch

if TYPE_CHECKING:  # annotations only: spec imports nothing from here, but keep the layers thin
    from qnm_hw.hardware.neuromorphic.spec import NetworkSpec

SpikeFn = Callable[[torch.Tensor], torch.Tensor]


class FastSigmoidSpike(torch.autograd.Function):
    """Heaviside step forward; ``d/dx = 1 / (1 + alpha |x|)^2`` backward (Zenke & Ganguli 2018).

    ``x = v - 1`` (the voltage above threshold). The backward is the exact derivative of the
    smooth stand-in ``x / (1 + alpha |x|)`` (see :func:`soft_spike`), which the gradient tests use.
    """

    @staticmethod
    def forward(ctx, x: torch.Tensor, alpha: float) -> torch.Tensor:  # noqa: D102
        ctx.save_for_backward(x)
        ctx.alpha = alpha
        return (x > 0).to(x.dtype)

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> tuple[torch.Tensor, None]:  # noqa: D102
        (x,) = ctx.saved_tensors
        return grad / (1.0 + ctx.alpha * x.abs()) ** 2, None


def surrogate_spike(alpha: float = 10.0) -> SpikeFn:
    """The training spike function: hard spikes, fast-sigmoid surrogate gradient."""
    return lambda x: FastSigmoidSpike.apply(x, alpha)


def soft_spike(alpha: float = 10.0) -> SpikeFn:
    """A smooth spike value ``x / (1 + alpha |x|)`` whose true derivative is the surrogate.

    Only for verifying the BPTT chain against finite differences: with this spike value the
    network is differentiable, and autograd through it must match finite differences.
    """
    return lambda x: x / (1.0 + alpha * x.abs())


def lif_step(
    J: torch.Tensor,
    v: torch.Tensor,
    ref: torch.Tensor,
    *,
    dt: float,
    tau_rc: float,
    tau_ref: float,
    min_voltage: float,
    spike_fn: SpikeFn | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """One Nengo LIF step. Returns ``(spikes, v, ref)``; spikes are 0/1 (not 1/dt).

    ``spike_fn`` (None = hard threshold without gradient) maps ``v - 1`` to the spike value
    passed downstream; reset and refractory use the hard mask either way.
    """
    ref = ref - dt
    delta_t = torch.clamp(dt - ref, 0.0, dt)
    # x / (-tau) is -x / tau exactly (negation is exact in IEEE arithmetic): one op fewer.
    v = v - (J - v) * torch.expm1(delta_t / -tau_rc)
    spiked = v > 1.0
    spikes = spiked.to(v.dtype) if spike_fn is None else spike_fn(v - 1.0)
    # Spike time within the step (Nengo: dt + tau_rc * log1p(-(v - 1) / (J - 1))), kept only
    # where a spike happened (J > 1 there). The other lanes' values are discarded by the
    # final where, so they need no safe denominator; and 1 - v is -(v - 1) exactly. Each op
    # saved counts: the learner runs this 40 times per update, dispatch is its cost.
    with torch.no_grad():
        t_spike = dt + tau_rc * torch.log1p((1.0 - v) / (J - 1.0))
        ref = torch.where(spiked, tau_ref + t_spike, ref)
    if min_voltage > float("-inf"):
        v = torch.clamp(v, min=min_voltage)
    v = v.masked_fill(spiked, 0.0)
    return spikes, v, ref


@dataclass
class WindowParams:
    """Tensors of one network for :func:`run_window`, gains and biases with threshold folded in.

    Shapes: ``w_h [n_h, I]``, ``gain_h, bias_h, c_h [n_h]``, ``w_o [n_o, n_h]``, ``gain_o, bias_o,
    c_o [n_o]``; guard (optional) ``w_gi [n_g, I]``, ``gain_g, bias_g [n_g]``, ``w_go [n_o, n_g]``.
    """

    w_h: torch.Tensor
    gain_h: torch.Tensor
    bias_h: torch.Tensor
    c_h: torch.Tensor
    w_o: torch.Tensor
    gain_o: torch.Tensor
    bias_o: torch.Tensor
    c_o: torch.Tensor
    w_gi: torch.Tensor | None = None
    gain_g: torch.Tensor | None = None
    bias_g: torch.Tensor | None = None
    w_go: torch.Tensor | None = None


@dataclass
class WindowResult:
    """Spike counts of one window (float tensors; differentiable under a surrogate)."""

    out_counts: torch.Tensor
    hidden_counts: torch.Tensor
    guard_counts: torch.Tensor | None
    hidden_raster: torch.Tensor | None


def run_window(
    p: WindowParams,
    x: torch.Tensor,
    *,
    steps: int,
    dt: float,
    tau_rc: float,
    tau_ref: float,
    tau_syn: float,
    min_voltage: float,
    spike_fn: SpikeFn | None = None,
    record: bool = False,
) -> WindowResult:
    """Run one decision window from rest for a batch ``x [B, I]`` (input held constant).

    The populations are fused into one state vector of ``N = n_h + n_o + n_g`` lanes (hidden,
    output, guard), so each step is one LIF step and one matmul whatever the architecture: the
    synaptic current obeys ``I <- a I + u + s M`` with ``M`` holding the hidden -> output and
    guard -> output weights (times ``(1 - a) / dt``), and guard lanes get gain 0 and their
    constant current as bias (they have no synapse).

    Stacked networks (:func:`stack_params`: S networks' weights on a leading axis, ``x [S, B,
    I]``) run as one window of batched matmuls; each network's counts are bit for bit those of
    its own window (the same operations on each slice; tests/algorithms/test_seed_batch.py).
    """
    lead = x.shape[:-1]  # (B,) or, stacked, (S, B)
    dtype, device = x.dtype, x.device
    a = float(torch.exp(torch.tensor(-dt / tau_syn, dtype=torch.float64)))
    b = 1.0 - a
    n_h, n_o = p.w_h.shape[-2], p.w_o.shape[-2]
    n_g = 0 if p.w_gi is None else p.w_gi.shape[-2]
    N = n_h + n_o + n_g
    hs, os_, gs = slice(0, n_h), slice(n_h, n_h + n_o), slice(n_h + n_o, N)
    M = torch.zeros(*p.w_o.shape[:-2], N, N, dtype=dtype, device=device)
    M[..., hs, os_] = (b / dt) * p.w_o.mT
    u = torch.cat([b * (x @ p.w_h.mT + p.c_h), (b * p.c_o).expand(*lead, n_o)], dim=-1)
    gain = torch.cat([p.gain_h, p.gain_o], dim=-1)
    bias = torch.cat([p.bias_h, p.bias_o], dim=-1).expand(*lead, n_h + n_o)
    if n_g:
        M[..., gs, os_] = (b / dt) * p.w_go.mT
        u = torch.cat([u, torch.zeros(*lead, n_g, dtype=dtype, device=device)], dim=-1)
        gain = torch.cat([gain, gain.new_zeros(*gain.shape[:-1], n_g)], dim=-1)
        bias = torch.cat([bias, p.gain_g * (x @ p.w_gi.mT) + p.bias_g], dim=-1)
    kw = dict(dt=dt, tau_rc=tau_rc, tau_ref=tau_ref, min_voltage=min_voltage, spike_fn=spike_fn)
    v = torch.zeros(*lead, N, dtype=dtype, device=device)
    ref = torch.zeros_like(v)
    cur = torch.zeros_like(v)
    counts = torch.zeros_like(v)
    synapse = torch.addmm if x.dim() == 2 else torch.baddbmm
    raster = [] if record else None
    for _ in range(steps):
        s, v, ref = lif_step(torch.addcmul(bias, gain, cur), v, ref, **kw)
        cur = synapse(torch.add(u, cur, alpha=a), s, M)
        counts = counts + s
        if record:
            raster.append(s[..., hs].detach() > 0.5)
    return WindowResult(
        out_counts=counts[..., os_],
        hidden_counts=counts[..., hs],
        guard_counts=counts[..., gs] if n_g else None,
        hidden_raster=torch.stack(raster, dim=-2) if record else None,
    )


def stack_params(params: list[WindowParams]) -> WindowParams:
    """S networks' :class:`WindowParams` on a leading axis, for one stacked :func:`run_window`.

    Matrices become ``[S, rows, cols]``, per-neuron vectors ``[S, 1, n]`` (they broadcast over
    the batch). ``torch.stack`` is differentiable: gradients of a stacked window flow back to
    each network's own tensors.
    """

    def field(name: str) -> torch.Tensor | None:
        values = [getattr(p, name) for p in params]
        if values[0] is None:
            return None
        out = torch.stack(values)
        return out if values[0].dim() == 2 else out[:, None, :]

    return WindowParams(**{f.name: field(f.name) for f in fields(WindowParams)})


def window_params(spec, dtype: torch.dtype = torch.float64, device: str = "cpu") -> WindowParams:
    """The :class:`WindowParams` of a :class:`~qnm_hw.hardware.neuromorphic.spec.NetworkSpec`."""
    eff = spec.effective()
    t = lambda a: torch.as_tensor(a, dtype=dtype, device=device)  # noqa: E731
    p = WindowParams(
        w_h=t(spec.w_hidden),
        gain_h=t(eff["gain_hidden"]),
        bias_h=t(eff["bias_hidden"]),
        c_h=t(spec.c_hidden),
        w_o=t(spec.w_out),
        gain_o=t(eff["gain_out"]),
        bias_o=t(eff["bias_out"]),
        c_o=t(spec.c_out),
    )
    if spec.guard is not None:
        p.w_gi = t(spec.guard.w_in)
        p.gain_g = t(eff["gain_guard"])
        p.bias_g = t(eff["bias_guard"])
        p.w_go = t(spec.guard.w_out)
    return p


class Dynamics(abc.ABC):
    """What a neuromorphic target executes, as a differentiable torch window: the learner's seam.

    Every backend declares its dynamics (:meth:`NeuromorphicBackend.dynamics`) and the learner
    trains through them, so what is trained is what the target runs. ``name`` is what a bundle
    states about its network.
    """

    name: ClassVar[str]

    def conform(self, spec: NetworkSpec) -> NetworkSpec:
        """``spec`` with the constants these dynamics imply, stating them (``spec.dynamics``)."""
        return spec.replace(dynamics=self.name)

    def refractory_choices(self, spec: NetworkSpec) -> tuple[float, ...]:
        """Refractory periods (s) a port onto these dynamics may give ``spec``, its own first.

        Dynamics that execute the refractory period as the spec states it offer only that one;
        a target that rounds it (Loihi: whole steps) offers the roundings a port chooses among.
        """
        return (spec.tau_ref,)

    @abc.abstractmethod
    def window(
        self,
        p: WindowParams,
        x: torch.Tensor,
        spec: NetworkSpec,
        *,
        spike_fn: SpikeFn | None = None,
        record: bool = False,
    ) -> WindowResult:
        """One decision window from rest for ``x [B, I]``; ``spec`` gives the time constants."""


class NengoLIF(Dynamics):
    """Nengo's LIF (:func:`run_window`): torch-lif and nengo-cpu execute exactly this."""

    name = "nengo-lif"

    def window(
        self,
        p: WindowParams,
        x: torch.Tensor,
        spec: NetworkSpec,
        *,
        spike_fn: SpikeFn | None = None,
        record: bool = False,
    ) -> WindowResult:
        """:func:`run_window` with the spec's constants."""
        return run_window(
            p,
            x,
            steps=spec.steps,
            dt=spec.dt,
            tau_rc=spec.tau_rc,
            tau_ref=spec.tau_ref,
            tau_syn=spec.tau_syn,
            min_voltage=spec.min_voltage,
            spike_fn=spike_fn,
            record=record,
        )


class NIRCubaLIF(Dynamics):
    """NIR's neurons integrated as the NIR spec states them: forward Euler, no refractory period.

    Per step of ``dt`` (all states 0 at the start of a decision, every derivative evaluated at
    the previous state, layers in graph order within the step):

    * CubaLIF (hidden, output): ``v += dt / tau_mem (v_leak - v + r I)``, then
      ``I += dt / tau_syn (-I + w_in u)`` with ``u`` the Affine output of this step (hidden: ``W x
      + c`` with ``x`` held constant; output: ``W_o s_h + W_g s_g + c`` with this step's spikes);
    * LIF (guard): ``v += dt / tau (v_leak - v + r u)``, ``u`` its Affine output;
    * spike when ``v > v_threshold``, then ``v = v_reset`` (0); spikes are unit-area events
      (``1 / dt`` for one step), so a spike moves I by ``w / tau_syn`` whatever dt is.

    These are exactly NIR's ODEs (``tau_syn dI/dt = -I + w_in S``, ``tau_mem dv/dt = (v_leak - v)
    + r I``) under the simplest integrator, so a reader that follows the NIR graph alone — no
    refractory period, no voltage floor, no metadata — reproduces the decisions. Gains and
    biases here are threshold-folded (``v / v_threshold``), which Euler preserves.
    """

    name = "nir-cubalif"

    def conform(self, spec: NetworkSpec) -> NetworkSpec:
        """NIR neurons have no refractory period and no voltage floor."""
        return spec.replace(tau_ref=0.0, min_voltage=float("-inf"), dynamics=self.name)

    def window(
        self,
        p: WindowParams,
        x: torch.Tensor,
        spec: NetworkSpec,
        *,
        spike_fn: SpikeFn | None = None,
        record: bool = False,
    ) -> WindowResult:
        """One window of forward-Euler NIR dynamics from rest (lanes fused as in run_window)."""
        B, dt = x.shape[0], spec.dt
        kv, ki = dt / spec.tau_rc, dt / spec.tau_syn
        n_h, n_o = p.w_h.shape[0], p.w_o.shape[0]
        n_g = 0 if p.w_gi is None else p.w_gi.shape[0]
        z = lambda n: torch.zeros(B, n, dtype=x.dtype, device=x.device)  # noqa: E731
        u_h = x @ p.w_h.T + p.c_h
        j_g = p.gain_g * (x @ p.w_gi.T) + p.bias_g if n_g else None
        v_h, i_h, v_o, i_o, v_g = z(n_h), z(n_h), z(n_o), z(n_o), z(n_g)
        c_h, c_o, c_g = z(n_h), z(n_o), z(n_g)
        hard = spike_fn is None
        raster = [] if record else None
        for _ in range(spec.steps):
            v_h = v_h + kv * (p.bias_h - v_h + p.gain_h * i_h)
            i_h = i_h + ki * (u_h - i_h)
            s_h, v_h = _spike(v_h, spike_fn, hard)
            drive = (s_h / dt) @ p.w_o.T + p.c_o
            if n_g:
                v_g = v_g + kv * (j_g - v_g)
                s_g, v_g = _spike(v_g, spike_fn, hard)
                drive = drive + (s_g / dt) @ p.w_go.T
                c_g = c_g + s_g
            v_o = v_o + kv * (p.bias_o - v_o + p.gain_o * i_o)
            i_o = i_o + ki * (drive - i_o)
            s_o, v_o = _spike(v_o, spike_fn, hard)
            c_h, c_o = c_h + s_h, c_o + s_o
            if record:
                raster.append(s_h.detach() > 0.5)
        return WindowResult(
            out_counts=c_o,
            hidden_counts=c_h,
            guard_counts=c_g if n_g else None,
            hidden_raster=torch.stack(raster, dim=1) if record else None,
        )


def _spike(
    v: torch.Tensor, spike_fn: SpikeFn | None, hard: bool
) -> tuple[torch.Tensor, torch.Tensor]:
    """Threshold 1 (folded), reset to 0; the spike value through ``spike_fn`` when training."""
    spiked = v > 1.0
    s = spiked.to(v.dtype) if hard else spike_fn(v - 1.0)
    return s, torch.where(spiked, torch.zeros_like(v), v)


class NIRPortable(Dynamics):
    """NIR's CubaLIF as Rockpool, Sinabs, Norse and snnTorch integrate it: the portable flavour.

    Measured on each reader's own NIR import (docs/nir-readers.md), the four share what
    :class:`NIRCubaLIF` does not: the synaptic current is updated before the voltage within a
    step (the voltage sees this step's current), and none of them can add a neuron bias to the
    voltage without filtering it (snnTorch refuses ``v_leak``, Sinabs needs it 0, Norse adds it
    to the synapse as well and starts both states at it). Per step of ``dt`` (states 0 at the
    start of a decision; gains and biases threshold-folded):

    * CubaLIF (hidden, output): ``I += dt / tau_syn (u + bias / gain - I)``, then
      ``v += dt / tau_mem (gain I - v)``, with ``u`` the Affine output of this step (hidden:
      ``W x + c``, ``x`` held; output: ``W_o s_h / dt + W_g s_g / dt + c``): the bias is a
      current through the synapse (NIR: Affine bias ``c + bias / gain``, ``v_leak = 0``);
    * guard (no synapse): ``v += dt / tau (gain W x + bias - v)`` (a CubaLIF with
      ``tau_syn = dt`` is the same neuron, which is how the readers' files carry it);
    * ``reset = "subtract"`` (Rockpool, Sinabs): ``n = floor(v)`` spikes when ``v >= 1``, then
      ``v -= n``; ``reset = "zero"`` (NIR's ``v_reset``; Norse, snnTorch): one spike when
      ``v > 1``, then ``v = 0`` (:class:`NIRPortableZero`). Spikes are unit-area events
      (``n / dt``).
    """

    name = "nir-portable"
    reset: ClassVar[str] = "subtract"

    def conform(self, spec: NetworkSpec) -> NetworkSpec:
        """No refractory period and no voltage floor (the readers have neither)."""
        return spec.replace(tau_ref=0.0, min_voltage=float("-inf"), dynamics=self.name)

    def _spike(
        self, v: torch.Tensor, spike_fn: SpikeFn | None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        if self.reset == "zero":
            return _spike(v, spike_fn, spike_fn is None)
        n = torch.where(v >= 1.0, torch.floor(v), torch.zeros_like(v)).detach()
        s = n if spike_fn is None else spike_fn(v - 1.0) + (n - (v > 1.0).to(v.dtype))
        return s, v - n

    def window(
        self,
        p: WindowParams,
        x: torch.Tensor,
        spec: NetworkSpec,
        *,
        spike_fn: SpikeFn | None = None,
        record: bool = False,
    ) -> WindowResult:
        """One window from rest (see the class docstring)."""
        B, dt = x.shape[0], spec.dt
        kv, ki = dt / spec.tau_rc, dt / spec.tau_syn
        n_h, n_o = p.w_h.shape[0], p.w_o.shape[0]
        n_g = 0 if p.w_gi is None else p.w_gi.shape[0]
        z = lambda n: torch.zeros(B, n, dtype=x.dtype, device=x.device)  # noqa: E731
        u_h = x @ p.w_h.T + p.c_h + p.bias_h / p.gain_h
        c_o = p.c_o + p.bias_o / p.gain_o
        j_g = p.gain_g * (x @ p.w_gi.T) + p.bias_g if n_g else None
        v_h, i_h, v_o, i_o, v_g = z(n_h), z(n_h), z(n_o), z(n_o), z(n_g)
        c_h, c_out, c_g = z(n_h), z(n_o), z(n_g)
        raster = [] if record else None
        for _ in range(spec.steps):
            i_h = i_h + ki * (u_h - i_h)
            v_h = v_h + kv * (p.gain_h * i_h - v_h)
            s_h, v_h = self._spike(v_h, spike_fn)
            drive = (s_h / dt) @ p.w_o.T + c_o
            if n_g:
                v_g = v_g + kv * (j_g - v_g)
                s_g, v_g = self._spike(v_g, spike_fn)
                drive = drive + (s_g / dt) @ p.w_go.T
                c_g = c_g + s_g
            i_o = i_o + ki * (drive - i_o)
            v_o = v_o + kv * (p.gain_o * i_o - v_o)
            s_o, v_o = self._spike(v_o, spike_fn)
            c_h, c_out = c_h + s_h, c_out + s_o
            if record:
                raster.append(s_h.detach() > 0.5)
        return WindowResult(
            out_counts=c_out,
            hidden_counts=c_h,
            guard_counts=c_g if n_g else None,
            hidden_raster=torch.stack(raster, dim=1) if record else None,
        )


class NIRPortableZero(NIRPortable):
    """:class:`NIRPortable` with NIR's reset to ``v_reset`` (0), as Norse and snnTorch reset."""

    name = "nir-portable-zero"
    reset: ClassVar[str] = "zero"
