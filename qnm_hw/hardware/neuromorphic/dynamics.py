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


@dataclass(frozen=True)
class SurrogateSpike:
    """The training spike function: hard spikes, fast-sigmoid surrogate gradient.

    A value, not a closure, so :func:`run_window` can recognise it and run the window as one
    autograd node (:class:`FusedLIFWindow`) to the same bits.
    """

    alpha: float = 10.0

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        """``FastSigmoidSpike.apply(x, alpha)``."""
        return FastSigmoidSpike.apply(x, self.alpha)


def surrogate_spike(alpha: float = 10.0) -> SpikeFn:
    """The training spike function: hard spikes, fast-sigmoid surrogate gradient."""
    return SurrogateSpike(float(alpha))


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
    v_mid, spiked, _, v, ref = lif_update(
        J, v, ref, dt=dt, tau_rc=tau_rc, tau_ref=tau_ref, min_voltage=min_voltage
    )
    spikes = spiked.to(v.dtype) if spike_fn is None else spike_fn(v_mid - 1.0)
    return spikes, v, ref


def lif_update(
    J: torch.Tensor,
    v: torch.Tensor,
    ref: torch.Tensor,
    *,
    dt: float,
    tau_rc: float,
    tau_ref: float,
    min_voltage: float,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`lif_step`'s state update, without the spike value.

    Returns ``(v_mid, spiked, leak, v, ref)``: the voltage after the leaky integration and
    before the floor and the reset, its spike mask (``v_mid > 1``), the step's leak factor
    ``expm1(-delta_t / tau_rc)`` (``v_mid = v - (J - v) leak``), and the next voltage and
    refractory timer. :class:`FusedLIFWindow` keeps the first three for its backward.
    """
    ref = ref - dt
    delta_t = torch.clamp(dt - ref, 0.0, dt)
    # x / (-tau) is -x / tau exactly (negation is exact in IEEE arithmetic): one op fewer.
    leak = torch.expm1(delta_t / -tau_rc)
    v_mid = v - (J - v) * leak
    spiked = v_mid > 1.0
    # Spike time within the step (Nengo: dt + tau_rc * log1p(-(v - 1) / (J - 1))), kept only
    # where a spike happened (J > 1 there). The other lanes' values are discarded by the
    # final where, so they need no safe denominator; and 1 - v is -(v - 1) exactly. Each op
    # saved counts: the learner runs this 40 times per update, dispatch is its cost.
    with torch.no_grad():
        t_spike = dt + tau_rc * torch.log1p((1.0 - v_mid) / (J - 1.0))
        ref = torch.where(spiked, tau_ref + t_spike, ref)
    v = torch.clamp(v_mid, min=min_voltage) if min_voltage > float("-inf") else v_mid
    return v_mid, spiked, leak, v.masked_fill(spiked, 0.0), ref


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

    A training window (``spike_fn`` a :class:`SurrogateSpike`, gradients on, no raster) runs as
    one autograd node, :class:`FusedLIFWindow`: the same forward without a graph and a written
    backward, to the same bits as autograd through the step-by-step window
    (tests/hardware/neuromorphic/test_fused_window.py).
    """
    lanes = _lanes(p, x, dt=dt, tau_syn=tau_syn)
    consts = dict(dt=dt, tau_rc=tau_rc, tau_ref=tau_ref, min_voltage=min_voltage)
    if isinstance(spike_fn, SurrogateSpike) and not record and lanes.wants_grad():
        counts = FusedLIFWindow.apply(
            lanes.u, lanes.bias, lanes.gain, lanes.M, lanes.a, steps, spike_fn.alpha, consts
        )
        return lanes.result(counts, None)
    return _stepped_window(lanes, steps, consts, spike_fn, record)


def run_window_stepped(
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
    """:func:`run_window` without the fused node: autograd records every step (the reference).

    The same counts and, in a training window, the same gradients bit for bit; kept as the
    reference the fused node is tested and benchmarked against, and for spike functions other
    than :class:`SurrogateSpike` (:func:`soft_spike`), which :func:`run_window` runs this way.
    """
    lanes = _lanes(p, x, dt=dt, tau_syn=tau_syn)
    consts = dict(dt=dt, tau_rc=tau_rc, tau_ref=tau_ref, min_voltage=min_voltage)
    return _stepped_window(lanes, steps, consts, spike_fn, record)


@dataclass
class _Lanes:
    """The fused state's inputs (:func:`run_window`): drive, bias, gain, synaptic matrix."""

    u: torch.Tensor
    bias: torch.Tensor
    gain: torch.Tensor
    M: torch.Tensor
    a: float
    hs: slice
    os_: slice
    gs: slice

    def wants_grad(self) -> bool:
        """Whether autograd would record a window of these lanes."""
        tensors = (self.u, self.bias, self.gain, self.M)
        return torch.is_grad_enabled() and any(t.requires_grad for t in tensors)

    def result(self, counts: torch.Tensor, raster: list[torch.Tensor] | None) -> WindowResult:
        """The window's counts split by population (the raster stacked on the step axis)."""
        n_g = self.gs.stop - self.gs.start
        return WindowResult(
            out_counts=counts[..., self.os_],
            hidden_counts=counts[..., self.hs],
            guard_counts=counts[..., self.gs] if n_g else None,
            hidden_raster=torch.stack(raster, dim=-2) if raster is not None else None,
        )


def _lanes(p: WindowParams, x: torch.Tensor, *, dt: float, tau_syn: float) -> _Lanes:
    """Hidden, output and guard lanes of ``p`` fused into one state (:func:`run_window`)."""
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
    return _Lanes(u=u, bias=bias, gain=gain, M=M, a=a, hs=hs, os_=os_, gs=gs)


def _stepped_window(
    lanes: _Lanes, steps: int, consts: dict, spike_fn: SpikeFn | None, record: bool
) -> WindowResult:
    """The window step by step (autograd records every operation of a training window)."""
    v = torch.zeros_like(lanes.u)
    ref = torch.zeros_like(v)
    cur = torch.zeros_like(v)
    counts = torch.zeros_like(v)
    synapse = torch.addmm if v.dim() == 2 else torch.baddbmm
    raster = [] if record else None
    for _ in range(steps):
        s, v, ref = lif_step(
            torch.addcmul(lanes.bias, lanes.gain, cur), v, ref, **consts, spike_fn=spike_fn
        )
        cur = synapse(torch.add(lanes.u, cur, alpha=lanes.a), s, lanes.M)
        counts = counts + s
        if record:
            raster.append(s[..., lanes.hs].detach() > 0.5)
    return lanes.result(counts, raster)


class FusedLIFWindow(torch.autograd.Function):
    """A training window as one autograd node: forward without a graph, BPTT written out.

    ``apply(u, bias, gain, M, a, steps, alpha, consts)`` -> the window's spike counts ``[..., N]``
    (:func:`run_window`'s fused lanes). The forward is :func:`lif_step`'s operations in its
    order, with the fast-sigmoid surrogate's hard spikes; it keeps, per step, ``v - 1``, the
    leak factor, the spike mask, the current entering the step and the voltage floor's mask.
    The backward runs the steps in reverse with the operations autograd would run for the
    stepped window, in its order of accumulation (a sum of two terms is the same in either
    order, three or more are summed as the engine does: latest step first), so every gradient
    equals autograd's bit for bit, while the ~30 graph nodes per step and their saved tensors
    are gone. Reset and refractory carry no gradient, as in :func:`lif_step`.
    """

    @staticmethod
    def forward(ctx, u, bias, gain, M, a, steps, alpha, consts):  # noqa: D102
        floor = consts["min_voltage"] > float("-inf")
        v, ref, cur, counts = (torch.zeros_like(u) for _ in range(4))
        synapse = torch.addmm if u.dim() == 2 else torch.baddbmm
        saved: dict[str, list[torch.Tensor]] = {k: [] for k in ("x", "E", "spk", "cur", "keep")}
        for _ in range(steps):
            v_mid, spiked, leak, v, ref = lif_update(
                torch.addcmul(bias, gain, cur), v, ref, **consts
            )
            s = spiked.to(v.dtype)
            if floor:
                saved["keep"].append(v_mid >= consts["min_voltage"])
            saved["cur"].append(cur)
            cur = synapse(torch.add(u, cur, alpha=a), s, M)
            counts = counts + s
            saved["x"].append(v_mid - 1.0)
            saved["E"].append(leak)
            saved["spk"].append(spiked)
        ctx.save_for_backward(M, gain, *(t for k in saved for t in saved[k]))
        ctx.steps, ctx.a, ctx.alpha, ctx.floor = steps, a, alpha, floor
        return counts

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, g_counts):  # noqa: D102
        M, gain, *rest = ctx.saved_tensors
        T = ctx.steps
        x, E, spk, cur = (rest[k * T : (k + 1) * T] for k in range(4))
        keep = rest[4 * T :] if ctx.floor else None
        grads = _WindowGrads(ctx.needs_input_grad[:4], M, gain)
        g_cur = g_v = None  # gradients of the step's outputs: current and voltage
        for t in range(T - 1, -1, -1):
            g_s, carry = g_counts, None
            if g_cur is not None:  # the step's current reached a later step
                g_s = g_counts + grads.synapse(x[t], g_cur)
                carry = g_cur * ctx.a
            g_vt = g_s / (1.0 + ctx.alpha * x[t].abs()) ** 2
            if g_v is not None:  # the step's voltage reached a later step
                g_kept = g_v.masked_fill(spk[t], 0.0)
                if keep is not None:
                    g_kept = torch.where(keep[t], g_kept, 0.0)
                g_vt = g_vt + g_kept
            g_J = -g_vt * E[t]
            grads.drive(g_J, cur[t])
            if t == 0:
                break
            g_v = g_vt + (-g_J)
            g_cur = g_J * gain if carry is None else carry + g_J * gain
        return (*grads.result(), None, None, None, None)


class _WindowGrads:
    """The gradient sums of :class:`FusedLIFWindow`'s inputs, accumulated as autograd does."""

    def __init__(self, needs: tuple[bool, ...], M: torch.Tensor, gain: torch.Tensor) -> None:
        self.need_u, self.need_bias, self.need_gain, self.need_M = needs
        self.M, self.gain = M, gain
        self.stacked = M.dim() == 3
        self.u = self.bias = self.gain_grad = self.M_grad = None

    @staticmethod
    def _add(total: torch.Tensor | None, term: torch.Tensor) -> torch.Tensor:
        return term if total is None else total + term

    def synapse(self, x: torch.Tensor, g_cur: torch.Tensor) -> torch.Tensor:
        """Through ``cur = u + a cur' + s M`` (addmm / baddbmm): the spikes' gradient."""
        s = (x > 0).to(x.dtype)
        if self.stacked:
            if self.need_M:
                self.M_grad = self._add(self.M_grad, s.transpose(1, 2).bmm(g_cur))
            g_s = g_cur.bmm(self.M.transpose(1, 2))
        else:
            if self.need_M:
                self.M_grad = self._add(self.M_grad, s.t().mm(g_cur))
            g_s = g_cur.mm(self.M.t())
        if self.need_u:
            self.u = self._add(self.u, g_cur)
        return g_s

    def drive(self, g_J: torch.Tensor, cur: torch.Tensor) -> None:
        """Through ``J = bias + gain cur`` (addcmul): bias and gain."""
        if self.need_bias:
            self.bias = self._add(self.bias, g_J)
        if self.need_gain:
            self.gain_grad = self._add(self.gain_grad, (g_J * cur).sum_to_size(self.gain.shape))

    def result(self) -> tuple[torch.Tensor | None, ...]:
        """Gradients of ``u, bias, gain, M``."""
        return self.u, self.bias, self.gain_grad, self.M_grad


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
