"""``loihi-emu`` and ``loihi``: the network on nengo-loihi 1.1 (its discretised emulator or a chip).

How the spec maps onto Loihi (``input_mode = "bias"``, the default on the emulator):

* hidden, guard and output populations are nengo Ensembles placed on the chip (Loihi LIF
  compartments: ``decay_v`` and ``decay_u`` are 12-bit, voltage, current and bias are integers,
  weights 8-bit with a per-connection exponent, refractory period in whole steps);
* hidden -> output and guard -> output are on-chip neuron connections with the spec's Lowpass
  synapse (Loihi's ``decay_u``);
* the *inputs* do not travel as spikes. nengo-loihi would send a Node's value through host-side
  on/off encoder neurons and a 5 ms decode synapse, which over a 20 ms window is mostly encoder
  noise (the naive mapping, ``input_mode = "node"``, kept for comparison). A constant input is
  exactly what a compartment bias represents, so the input current of each step — the input
  Lowpass evaluated on the host, as nengo-loihi itself filters a Node connection's synapse on the
  host — is written into the hidden compartments' bias before the step, and the guard's constant
  current into the guard compartments' bias once per decision;
* scales: each bias-driven population is built with a bias equal to the largest current it can
  see (``|gain| (|W| @ input_bound) + |bias|``, or the per-layer ``scales`` table / a calibration
  record), so nengo-loihi's discretiser picks integer bias and threshold scales with headroom;
* the guard's large inhibitory weights would set the output block's weight scale and leave the
  hidden -> output weights a few bits: each guard neuron is fanned out into ``R`` identical copies
  carrying ``w / R`` (same bias, same spikes), with ``R`` chosen so the guard weights are no larger
  than the hidden -> output weights;
* Loihi's refractory period is whole steps while Nengo re-enters mid-step, so Loihi neurons fire
  slower (~10% here). ``rate_match`` (off by default) fits a per-layer affine current correction
  matching the steady-state rate curves (nengo_loihi's LoihiLIF rates vs Nengo's); measured, it
  *lowers* 20 ms argmax agreement (0.51 vs 0.77 on a random network), because counts over a short
  window are dominated by first-spike latency, which the correction shifts. What does work is
  making decisions robust on the network side: ``learner.margin_finetune`` trains the spike-count
  margins of the policy's decisions above the chip's +-1-spike discrepancies.

On hardware (``target = "loihi"``) the inputs use nengo-loihi's standard Node path: writing biases
every step needs the emulator's state (on a chip it would need a custom SNIP, not written here).
"""

from __future__ import annotations

import importlib.util
import json
import math
import time
import warnings
from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np
import pydantic
from nengo_loihi.builder.discretize import BIAS_MAN_MAX, BIAS_MAX
from nengo_loihi.neurons import loihi_lif_rates

from qnm_hw.core.errors import ConfigError, FileFormatError
from qnm_hw.core.registry import Availability
from qnm_hw.hardware.neuromorphic.backend import NeuromorphicBackend, NeuromorphicOptions, Runner
from qnm_hw.hardware.neuromorphic.nengo_cpu import state_arrays
from qnm_hw.hardware.neuromorphic.nengo_net import lif_type, nengo, quiet_import
from qnm_hw.hardware.neuromorphic.spec import NetworkSpec
from qnm_hw.hardware.records import load_record, resolve_record_path


class LoihiOptions(NeuromorphicOptions):
    """Options of the nengo-loihi backend.

    Attributes:
        target: ``sim`` (the emulator) or ``loihi`` (a chip through Intel NxSDK).
        input_mode: ``bias`` (inputs written into compartment biases; emulator only) or
            ``node`` (nengo-loihi's standard Node input through on/off encoder spikes).
        input_bound: Largest |input| expected; sets the hidden layer's bias scale.
        guard_fanout: Copies per guard neuron; 0 = chosen automatically (see module doc).
        rate_match: Steady-state rate correction for Loihi's whole-step refractory period
            (off: measured to hurt over 20 ms windows, see module doc).
        scales: Per-layer largest current (``hidden``, ``guard``) overriding the bound.
        scale_factors: Per-layer multipliers of the computed per-neuron bound (what the
            ``quantization`` calibration job fits; relative, so they carry across networks).
        calibration: A calibration record (``qnm-hw calibrate --neuro``) with
            ``scale_factors`` (or an absolute ``scales`` table); validated and identity-checked
            when the network is built. A relative path is looked up next to the profile, then
            in the shipped records.
        accept_stale_calibration: Use the record even if measured on another fingerprint or
            library version (otherwise refused).
    """

    target: Literal["sim", "loihi"] = "sim"
    input_mode: Literal["bias", "node"] = "bias"
    input_bound: float = pydantic.Field(default=1.0, gt=0)
    guard_fanout: int = pydantic.Field(default=0, ge=0, le=56)
    rate_match: bool = False
    scales: dict[str, float] = pydantic.Field(default_factory=dict)
    scale_factors: dict[str, float] = pydantic.Field(default_factory=dict)
    calibration: str | None = None
    accept_stale_calibration: bool = False

    @pydantic.field_validator("scales", "scale_factors")
    @classmethod
    def _known_layers(cls, v: dict[str, float]) -> dict[str, float]:
        bad = set(v) - {"hidden", "guard"}
        if bad:
            raise ValueError(f"unknown layers {sorted(bad)} in scales; use hidden, guard")
        if any(not (math.isfinite(s) and s > 0) for s in v.values()):
            raise ValueError("scales must be positive numbers")
        return v


def _load_scales(opts: LoihiOptions) -> dict[str, float]:
    scales = dict(opts.scales)
    if opts.calibration:
        path = Path(opts.calibration)
        try:
            record = json.loads(path.read_text(encoding="utf-8"))
            table = record["scales"]
            scales.update({k: float(table[k]) for k in ("hidden", "guard") if k in table})
        except (OSError, ValueError, KeyError, TypeError) as err:
            raise FileFormatError(
                f"calibration record {path}: cannot read a 'scales' table ({err}); "
                "write one with the calibration job or remove the option"
            ) from None
    return scales


def loihi_rate(J: np.ndarray, tau_rc: float, tau_ref: float, dt: float) -> np.ndarray:
    """Loihi LIF rate for constant current J (nengo_loihi's own rate model of its chip)."""
    J = np.asarray(J, dtype=np.float64)
    return loihi_lif_rates(nengo.LIF(tau_rc=tau_rc, tau_ref=tau_ref), J, 1.0, 0.0, dt)


def nengo_rate(J: np.ndarray, tau_rc: float, tau_ref: float) -> np.ndarray:
    """Nengo LIF rate for constant current J: ``1 / (tau_ref + tau_rc ln(1 + 1/(J-1)))``."""
    J = np.asarray(J, dtype=np.float64)
    out = np.zeros_like(J)
    m = J > 1
    out[m] = 1.0 / (tau_ref + tau_rc * np.log1p(1.0 / (J[m] - 1)))
    return out


def rate_match(spec: NetworkSpec, j_max: float) -> tuple[float, float]:
    """Affine current correction ``J' = k J + c`` making Loihi's rates match Nengo's.

    Fitted by least squares on the currents' working range (1, j_max], comparing the rate
    Nengo gives at J with the rate Loihi gives at ``kJ + c`` (grid search: small, exact, cheap).
    """
    js = np.linspace(1.0, max(j_max, 1.5), 200)[1:]
    target = nengo_rate(js, spec.tau_rc, spec.tau_ref)
    best = (float("inf"), 1.0, 0.0)
    for k in np.linspace(1.0, 2.5, 61):
        for c in np.linspace(-0.2, 0.4, 31):
            err = np.mean(
                (loihi_rate(k * js + c, spec.tau_rc, spec.tau_ref, spec.dt) - target) ** 2
            )
            if err < best[0]:
                best = (err, float(k), float(c))
    return best[1], best[2]


class LoihiRunner(Runner):
    """All agents in one nengo-loihi network; inputs as per-step compartment biases."""

    # nengo-loihi quantises at build time, so a weight change is a rebuild (~0.4 s here).
    cheap_weight_sync = False

    def __init__(self, spec: NetworkSpec, n_agents: int, backend: str, opts: LoihiOptions):
        super().__init__(spec, n_agents, backend)
        self.opts = opts
        self.build_warnings: list[str] = []
        self._scales = _load_scales(opts)
        self._build()

    # ------------------------------------------------------------------ mapping
    def _layer_scales(self) -> dict[str, np.ndarray]:
        s, eff, bound = self.spec, self.spec.effective(), self.opts.input_bound
        j_h = np.abs(eff["gain_hidden"]) * (np.abs(s.w_hidden) @ np.full(s.n_in, bound))
        j_h += np.abs(eff["gain_hidden"] * s.c_hidden) + np.abs(eff["bias_hidden"])
        out = {"hidden": j_h}
        if s.guard is not None:
            g = s.guard
            j_g = np.abs(eff["gain_guard"]) * (np.abs(g.w_in) @ np.full(s.n_in, bound))
            out["guard"] = j_g + np.abs(eff["bias_guard"])
        for k, v in self._scales.items():
            if k in out:
                out[k] = np.full_like(out[k], v)
        for k, f in self.opts.scale_factors.items():
            if k in out:
                out[k] = out[k] * f
        return {k: np.maximum(v, 1.0 + 1e-3) for k, v in out.items()}

    def _fanout(self) -> int:
        s = self.spec
        if s.guard is None:
            return 1
        if self.opts.guard_fanout:
            return self.opts.guard_fanout
        w_h = np.abs(s.effective()["gain_out"][:, None] * s.w_out).max()
        w_g = np.abs(s.effective()["gain_out"][:, None] * s.guard.w_out).max()
        return int(min(56, max(1, math.ceil(w_g / max(w_h, 1e-12)))))

    def _corrections(self, scales: dict[str, np.ndarray]) -> dict[str, tuple[float, float]]:
        if not self.opts.rate_match:
            return {k: (1.0, 0.0) for k in ("hidden", "guard", "output")}
        s = self.spec
        out = {k: rate_match(s, float(np.percentile(v, 90))) for k, v in scales.items()}
        # The output layer's currents are of the order of its bias plus a few spikes' worth.
        out["output"] = rate_match(s, 3.0)
        out.setdefault("guard", (1.0, 0.0))
        return out

    def _guard_population(
        self, eff: dict[str, Any], lif: Any, output: Any, syn: Any, inp: Any
    ) -> Any:
        """One agent's guard ensemble (each neuron repeated R times) wired into ``output``.

        ``inp`` is the agent's slice of the input node, or None in bias mode (the inputs are
        then written into the compartments' biases).
        """
        g, R = self.spec.guard, self._R
        k_o, _ = self._corr["output"]
        k_g, c_g = self._corr["guard"]
        g_bias = (
            np.repeat(self._scale["guard"], R)
            if inp is None
            else np.repeat(k_g * eff["bias_guard"] + c_g, R)
        )
        guard = nengo.Ensemble(
            g.n_guard * R, 1, neuron_type=lif, gain=np.ones(g.n_guard * R), bias=g_bias
        )
        w_go = np.repeat(k_o * eff["gain_out"][:, None] * g.w_out / R, R, axis=1)
        nengo.Connection(guard.neurons, output.neurons, transform=w_go, synapse=syn)
        if inp is not None:
            nengo.Connection(
                inp,
                guard.neurons,
                synapse=None,
                transform=np.repeat(k_g * eff["gain_guard"][:, None] * g.w_in, R, 0),
            )
        return guard

    def _build(self) -> None:
        nengo_loihi = quiet_import("nengo_loihi")

        s, eff = self.spec, self.spec.effective()
        self._scale = self._layer_scales()
        self._R = self._fanout()
        self._corr = self._corrections(self._scale)
        k_o, c_o = self._corr["output"]
        bias_mode = self.opts.input_mode == "bias"
        syn = nengo.Lowpass(s.tau_syn)
        self._agents = []
        with nengo.Network(seed=self.opts.seed) as net:
            nengo_loihi.add_params(net)
            self._x = np.zeros(self.n_agents * s.n_in)
            inp = None
            if not bias_mode:
                inp = nengo.Node(lambda t: self._x, size_out=self._x.size, label="inputs")
            for a in range(self.n_agents):
                lif = lif_type(s)
                k_h, c_h = self._corr["hidden"]
                h_bias = self._scale["hidden"] if bias_mode else k_h * eff["bias_hidden"] + c_h
                hidden = nengo.Ensemble(
                    s.n_hidden, 1, neuron_type=lif, gain=np.ones(s.n_hidden), bias=h_bias
                )
                output = nengo.Ensemble(
                    s.n_out,
                    1,
                    neuron_type=lif,
                    gain=np.ones(s.n_out),
                    bias=k_o * eff["bias_out"] + c_o,
                )
                w_ho = k_o * eff["gain_out"][:, None] * s.w_out
                nengo.Connection(hidden.neurons, output.neurons, transform=w_ho, synapse=syn)
                guard = None
                if s.guard is not None:
                    sl = slice(a * s.n_in, (a + 1) * s.n_in)
                    guard = self._guard_population(
                        eff, lif, output, syn, None if bias_mode else inp[sl]
                    )
                if not bias_mode:
                    sl = slice(a * s.n_in, (a + 1) * s.n_in)
                    nengo.Connection(
                        inp[sl],
                        hidden.neurons,
                        synapse=syn,
                        transform=k_h * eff["gain_hidden"][:, None] * s.w_hidden,
                    )
                self._agents.append((hidden, output, guard))
            if not bias_mode:
                self._probes = [
                    tuple(nengo.Probe(e.neurons) if e is not None else None for e in ag)
                    for ag in self._agents
                ]
        self._net = net
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            self.sim = nengo_loihi.Simulator(
                net, dt=s.dt, target=self.opts.target, seed=self.opts.seed, progress_bar=False
            )
        self.build_warnings = sorted({str(w.message) for w in caught})
        self._emu = self.sim.sims.get("emulator")
        if bias_mode:
            self._index_compartments()
        elif "host" in self.sim.sims:
            self._host_state = state_arrays(self.sim.sims["host"])
        else:
            self._host_state = []

    def _index_compartments(self) -> None:
        emu = self.sim.sims["emulator"]
        self._emu = emu
        info = emu.block_info

        def idx(ens):
            blocks = self.sim.model.objs[ens]["out"]
            blocks = blocks if isinstance(blocks, list) else [blocks]
            parts = [np.arange(info.slices[b].start, info.slices[b].stop) for b in blocks]
            scale = np.concatenate(
                [
                    np.broadcast_to(b.compartment.discretize_info["b_scale"], (len(p),))
                    for b, p in zip(blocks, parts, strict=True)
                ]
            )
            return np.concatenate(parts), scale

        h = [idx(a[0]) for a in self._agents]
        o = [idx(a[1]) for a in self._agents]
        self._h_idx = np.stack([i for i, _ in h])
        self._h_bscale = np.stack([b for _, b in h])
        self._o_idx = np.stack([i for i, _ in o])
        if self.spec.guard is not None:
            g = [idx(a[2]) for a in self._agents]
            self._g_idx = np.stack([i for i, _ in g])
            self._g_bscale = np.stack([b for _, b in g])

    # ------------------------------------------------------------------ running
    @staticmethod
    def _to_bias(values: np.ndarray) -> np.ndarray:
        """Real bias (already times b_scale) -> Loihi integer bias (12-bit mantissa, exp)."""
        v = np.clip(np.round(values), -BIAS_MAX, BIAS_MAX)
        r = np.maximum(np.abs(v) / BIAS_MAN_MAX, 1)
        exp = np.ceil(np.log2(r))
        return (np.round(v / 2**exp) * 2**exp).astype(np.int32)

    def _reset(self) -> None:
        if self._emu is None:
            return
        c = self._emu.compartment
        for arr in (c.input, c.current, c.voltage, c.spike_count, c.ref_count):
            arr[...] = 0
        c.spiked[...] = False

    def update_weights(self, spec: NetworkSpec) -> None:
        """Rebuild: nengo-loihi discretises weights at build time (scales depend on them).

        Measured on the bench: one rebuild for 10 agents costs tens of ms; for training,
        sync the emulator at evaluation points rather than after every update.
        """
        super().update_weights(spec)
        self.sim.close()
        self._build()

    def _run(self, x: np.ndarray, raster: bool):
        if self.opts.input_mode == "node":
            return self._run_node(x, raster)
        s, eff = self.spec, self.spec.effective()
        self._reset()
        comp = self._emu.compartment
        k_h, c_h = self._corr["hidden"]
        x64 = x.astype(np.float64)
        u = x64 @ s.w_hidden.T.astype(np.float64) + s.c_hidden  # [n, H]
        if s.guard is not None:
            k_g, c_g = self._corr["guard"]
            j_g = eff["gain_guard"] * (x64 @ s.guard.w_in.T.astype(np.float64)) + eff["bias_guard"]
            j_g = np.repeat(k_g * j_g + c_g, self._R, axis=1)
            comp.bias[self._g_idx] = self._to_bias(j_g * self._g_bscale)
        a = math.exp(-s.dt / s.tau_syn)
        cur = np.zeros_like(u)
        hr = np.zeros((self.n_agents, s.steps, s.n_hidden), dtype=np.uint8) if raster else None
        for t in range(s.steps):
            j_h = k_h * (eff["gain_hidden"] * cur + eff["bias_hidden"]) + c_h
            comp.bias[self._h_idx] = self._to_bias(j_h * self._h_bscale)
            self._emu.step()
            if raster:
                hr[:, t] = comp.spiked[self._h_idx]
            cur = a * cur + (1 - a) * u
        counts = comp.spike_count[self._o_idx]
        hidden = comp.spike_count[self._h_idx].sum(1)
        guard = (
            comp.spike_count[self._g_idx].sum(1) / self._R
            if s.guard is not None
            else np.zeros(self.n_agents)
        )
        return counts, hidden, guard, hr

    def _run_node(self, x: np.ndarray, raster: bool):
        # nengo-loihi's standard path. Its Simulator.reset() is not implemented, so zero the
        # chip state and the host-side encoder state by hand.
        self._reset()
        for arr in self._host_state:
            arr[...] = 0
        self.sim.clear_probes()
        self._x[:] = x.reshape(-1)
        self.sim.run_steps(self.spec.steps)
        d = self.sim.data
        counts = np.stack([(d[p[1]] > 0).sum(0) for p in self._probes])
        hid = np.stack([d[p[0]] > 0 for p in self._probes])
        guard = np.array(
            [(d[p[2]] > 0).sum() / self._R if p[2] is not None else 0 for p in self._probes]
        )
        return counts, hid.sum((1, 2)), guard, hid.astype(np.uint8) if raster else None

    def close(self) -> None:
        """Close the nengo-loihi simulator."""
        if not self.closed:
            self.sim.close()
        super().close()


class LoihiBackend(NeuromorphicBackend):
    """nengo-loihi 1.1: the Loihi emulator (``target = "sim"``) or a Loihi chip."""

    Options: ClassVar[type[NeuromorphicOptions]] = LoihiOptions

    def _calibrated_options(self) -> LoihiOptions:
        """The options with the calibration record's scales merged in (record validated)."""
        opts = self.options
        if not opts.calibration:
            return opts

        path = resolve_record_path(opts.calibration, self.profile.source)
        rec = load_record(path, self, force=opts.accept_stale_calibration)
        scales = {k: float(v) for k, v in rec.get("scales", {}).items() if k in ("hidden", "guard")}
        return opts.model_copy(
            update={
                "calibration": None,
                "scales": {**scales, **opts.scales},
                "scale_factors": {**rec.get("scale_factors", {}), **opts.scale_factors},
            }
        )

    @classmethod
    def availability(cls, options: LoihiOptions) -> Availability:
        """Emulator: nengo-loihi importable. Chip: Intel NxSDK (``nxsdk``) importable too."""
        if importlib.util.find_spec("nengo_loihi") is None:
            return Availability(
                False, "nengo-loihi is not installed: pip install nengo-loihi==1.1.0"
            )
        if options.target == "loihi" and importlib.util.find_spec("nxsdk") is None:
            return Availability(
                False,
                "Loihi hardware needs Intel NxSDK (Python module 'nxsdk'), which is not "
                "installed: it is not on PyPI (Intel distributes it to Neuromorphic Research "
                "Community members with access to a Loihi host); use the 'loihi-emu' profile "
                "for the emulator",
            )
        return Availability(True)

    def build(self, spec: NetworkSpec, n_agents: int) -> Runner:
        """Build one nengo-loihi network of all agents (discretised once)."""
        spec = self.prepare(spec, n_agents)
        if self.options.target == "loihi" and self.options.input_mode == "bias":
            raise ConfigError(
                f"{self.name}: input_mode 'bias' writes emulator state every step and exists "
                "only for target 'sim'; set input_mode = \"node\" for hardware"
            )
        if abs(spec.dt - 0.001) > 1e-12:
            raise ConfigError(f"{self.name}: Loihi runs at dt = 0.001 s, got dt = {spec.dt}")
        t0 = time.perf_counter()
        runner = LoihiRunner(spec, n_agents, self.name, self._calibrated_options())
        runner.build_s = time.perf_counter() - t0
        return runner
