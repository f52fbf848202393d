"""``loihi-emu`` and ``loihi``: the network on nengo-loihi 1.1 (its discretised emulator or a chip).

The Loihi mapping is a transform of the spec (:class:`~qnm_hw.hardware.neuromorphic.loihi_twin.
LoihiMapping`), handed to the shared Nengo builder (:func:`~qnm_hw.hardware.neuromorphic.nengo_net.
build_agents`), like every Nengo backend. With ``input_mode = "bias"`` (the default on the
emulator):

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
  host — is written into the hidden compartments' bias before the step, the guard's constant
  current into the guard compartments' bias once per decision, and the output's bias plus its
  filtered offset ``c_out`` (a NIR Affine bias) into the output compartments' bias every step;
* scales: each bias-driven population is built with a bias equal to the largest current it can
  see (``|gain| (|W| @ input_bound) + |gain c| + |bias|``, times the per-layer
  ``scale_factors`` of the profile or its calibration record, or the profile's absolute
  ``scales`` table), so nengo-loihi's discretiser picks bias and threshold scales with headroom;
* the guard's large inhibitory weights would set the output block's weight scale and leave the
  hidden -> output weights a few bits: each guard neuron is fanned out into ``R`` identical copies
  carrying ``w / R`` (same bias, same spikes), with ``R`` chosen so the guard weights are no larger
  than the hidden -> output weights.

Loihi's refractory period is whole steps while Nengo re-enters mid-step, and its state is
integer, so a network trained on Nengo's LIF loses decisions whose output margins are thin. The
remedy is to train through the chip's dynamics: :meth:`LoihiBackend.dynamics` is the bit-exact
differentiable twin (:mod:`loihi_twin`), which the learner trains through (``--neuro
loihi-emu``) and the port fine-tunes through.

On hardware (``target = "loihi"``) the inputs use nengo-loihi's standard Node path: writing biases
every step needs the emulator's state (on a chip it would need a custom SNIP, not written here).
"""

from __future__ import annotations

import importlib.util
import math
import time
import warnings
from typing import ClassVar, Literal

import numpy as np
import pydantic
import torch

from qnm_hw.core.errors import ConfigError
from qnm_hw.core.registry import Availability, Profile
from qnm_hw.hardware.neuromorphic.backend import (
    NeuromorphicBackend,
    NeuromorphicOptions,
    RecordOptions,
    Runner,
)
from qnm_hw.hardware.neuromorphic.dynamics import Dynamics, window_params
from qnm_hw.hardware.neuromorphic.loihi_twin import LoihiMapping, LoihiTwin, host_biases
from qnm_hw.hardware.neuromorphic.nengo_cpu import state_arrays
from qnm_hw.hardware.neuromorphic.nengo_net import build_agents, has_constants, nengo, quiet_import
from qnm_hw.hardware.neuromorphic.spec import NetworkSpec
from qnm_hw.hardware.record_schema import NeuroRecord
from qnm_hw.hardware.records import RecordSource


class LoihiOptions(RecordOptions):
    """Options of the nengo-loihi backend.

    Attributes:
        target: ``sim`` (the emulator) or ``loihi`` (a chip through Intel NxSDK).
        input_mode: ``bias`` (inputs written into compartment biases; emulator only) or
            ``node`` (nengo-loihi's standard Node input through on/off encoder spikes).
        input_bound: Largest |input| expected; sets the hidden layer's bias scale.
        guard_fanout: Copies per guard neuron; 0 = chosen automatically (see module doc).
        scales: Per-layer largest current (``hidden``, ``guard``) overriding the bound.
        scale_factors: Per-layer multipliers of the computed per-neuron bound (what the
            ``quantization`` calibration job fits; relative, so they carry across networks).
            Set here, they win over a record's.
        calibration: A calibration record (``qnm-hw calibrate --neuro``) with
            ``scale_factors`` (:class:`~qnm_hw.hardware.neuromorphic.backend.RecordOptions`);
            applied once, when :func:`~qnm_hw.hardware.neuromorphic.load_backend` builds the
            backend.
        accept_stale_calibration: Use the record even if measured on another fingerprint or
            library version (otherwise refused).
    """

    target: Literal["sim", "loihi"] = "sim"
    input_mode: Literal["bias", "node"] = "bias"
    input_bound: float = pydantic.Field(default=1.0, gt=0)
    guard_fanout: int = pydantic.Field(default=0, ge=0, le=56)
    scales: dict[str, float] = pydantic.Field(default_factory=dict)
    scale_factors: dict[str, float] = pydantic.Field(default_factory=dict)

    @pydantic.field_validator("scales", "scale_factors")
    @classmethod
    def _known_layers(cls, v: dict[str, float]) -> dict[str, float]:
        bad = set(v) - {"hidden", "guard"}
        if bad:
            raise ValueError(f"unknown layers {sorted(bad)} in scales; use hidden, guard")
        if any(not (math.isfinite(s) and s > 0) for s in v.values()):
            raise ValueError("scales must be positive numbers")
        return v

    def mapping(self) -> LoihiMapping:
        """The spec transform these options define."""
        return LoihiMapping(
            input_bound=self.input_bound,
            guard_fanout=self.guard_fanout,
            scales=dict(self.scales),
            scale_factors=dict(self.scale_factors),
        )


class LoihiRunner(Runner):
    """All agents in one nengo-loihi network; inputs as per-step compartment biases."""

    # nengo-loihi quantises at build time, so a weight change is a rebuild (~0.4 s here).
    cheap_weight_sync = False

    def __init__(self, spec: NetworkSpec, n_agents: int, backend: str, opts: LoihiOptions):
        super().__init__(spec, n_agents, backend)
        self.opts = opts
        self.mapping = opts.mapping()
        self.build_warnings: list[str] = []
        self._build()

    def _build(self) -> None:
        nengo_loihi = quiet_import("nengo_loihi")
        bias_mode = self.opts.input_mode == "bias"
        chip = self.mapping.chip_spec(self.spec, bias_inputs=bias_mode)
        self._R = self.mapping.fanout(self.spec)
        self._x = np.zeros(self.n_agents * chip.n_in)
        with nengo.Network(seed=self.opts.seed) as net:
            nengo_loihi.add_params(net)
            inp = one = None
            if not bias_mode:
                inp = nengo.Node(lambda t: self._x, size_out=self._x.size, label="inputs")
                one = nengo.Node(1.0, label="one") if has_constants(chip) else None
            self._agents = build_agents(chip, self.n_agents, inp, one)
            if not bias_mode:
                self._probes = [
                    tuple(nengo.Probe(e.neurons) if e is not None else None for e in ag)
                    for ag in ((a.hidden, a.output, a.guard) for a in self._agents)
                ]
        self._net = net
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            self.sim = nengo_loihi.Simulator(
                net, dt=chip.dt, target=self.opts.target, seed=self.opts.seed, progress_bar=False
            )
        self.build_warnings = sorted({str(w.message) for w in caught})
        self._emu = self.sim.sims.get("emulator")
        self._params = window_params(self.spec, torch.float64)
        if bias_mode:
            self._index_compartments()
        elif "host" in self.sim.sims:
            self._host_state = state_arrays(self.sim.sims["host"])
        else:
            self._host_state = []

    def _index_compartments(self) -> None:
        """Compartment indices of every agent's populations and their blocks' bias scales."""
        info = self._emu.block_info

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
            return np.stack([np.concatenate(parts)]), scale

        pops = [("hidden", 1)] + ([("guard", self._R)] if self.spec.guard else []) + [("output", 1)]
        self._idx, scales = {}, []
        for name, step in pops:
            found = [idx(getattr(a, name)) for a in self._agents]
            self._idx[name] = np.concatenate([i for i, _ in found])
            scales.append(found[0][1][::step])  # every agent's blocks are alike
        self._b_scale = torch.as_tensor(np.concatenate(scales), dtype=torch.float64)

    # ------------------------------------------------------------------ running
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
        self._reset()
        comp, ix = self._emu.compartment, self._idx
        with torch.no_grad():
            b_h, b_g, b_o = host_biases(
                self._params, torch.from_numpy(x).to(torch.float64), self._b_scale, self.spec
            )
        b_h, b_o = b_h.numpy().astype(np.int32), b_o.numpy().astype(np.int32)
        if b_g is not None:
            comp.bias[ix["guard"]] = np.repeat(b_g.numpy().astype(np.int32), self._R, axis=1)
        hr = np.zeros((self.n_agents, self.spec.steps, self.spec.n_hidden), np.uint8)
        for t in range(self.spec.steps):
            comp.bias[ix["hidden"]] = b_h[t]
            comp.bias[ix["output"]] = b_o[t]
            self._emu.step()
            if raster:
                hr[:, t] = comp.spiked[ix["hidden"]]
        counts = comp.spike_count[ix["output"]]
        hidden = comp.spike_count[ix["hidden"]].sum(1)
        guard = (
            comp.spike_count[ix["guard"]].sum(1) / self._R
            if b_g is not None
            else np.zeros(self.n_agents)
        )
        return counts, hidden, guard, hr if raster else None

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
    takes_records: ClassVar[bool] = True

    def __init__(self, profile: Profile, options: LoihiOptions) -> None:
        super().__init__(profile, options)
        self._mapped: LoihiOptions = options  # what dynamics() and build() map with
        self._source: RecordSource | None = None

    @property
    def calibration(self) -> RecordSource | None:
        """The record whose scale factors the mapping uses (None: uncalibrated)."""
        return self._source

    def apply_record(self, record: NeuroRecord, source: RecordSource | None = None) -> None:
        """Map with the record's scale factors from now on (the profile's own ones win).

        Called once by :func:`~qnm_hw.hardware.neuromorphic.load_backend`; nothing is read from
        disk when the twin or a network is built.
        """
        opts = self.options
        assert isinstance(opts, LoihiOptions)
        factors = {**(record.scale_factors or {}), **opts.scale_factors}
        self._mapped = opts.model_copy(update={"calibration": None, "scale_factors": factors})
        self._source = source or RecordSource.in_memory(record)

    def mapped_options(self) -> LoihiOptions:
        """The options the mapping uses: the profile's, with the applied record's factors."""
        return self._mapped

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

    def dynamics(self) -> Dynamics:
        """The bit-exact differentiable twin of the emulator under this profile's mapping.

        Raises:
            ConfigError: ``input_mode = "node"``: its on/off encoder spikes have no twin.
        """
        opts = self._mapped
        if opts.input_mode != "bias":
            raise ConfigError(
                f"{self.name}: the Loihi twin models input_mode 'bias'; input_mode 'node' "
                "(on/off encoder spikes) has no differentiable twin, so train on another "
                "profile and port"
            )
        return LoihiTwin(opts.mapping())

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
        runner = LoihiRunner(spec, n_agents, self.name, self._mapped)
        runner.build_s = time.perf_counter() - t0
        return runner
