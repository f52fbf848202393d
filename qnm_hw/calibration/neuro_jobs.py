"""Neuromorphic calibration jobs: ``quantization`` and ``timing``.

Both run a network on recorded inputs, handed in by the caller: the network to calibrate
for and a batch of its inputs. Calibration knows nothing of the forest or the agent; the
command line takes the default workload (prior rollouts in ``forest_uav_v0``, the run
config's untrained network) from :mod:`qnm_hw.hybrid.workload`, a port check its own policy
and observations.

* ``quantization`` (nengo-loihi profiles) — the Loihi mapping discretises each bias-driven
  layer against the largest current it may see (``scale_factors`` x the per-neuron bound, see
  :mod:`qnm_hw.hardware.neuromorphic.loihi`): a factor below 1 buys resolution and clips rare large
  currents, above 1 the reverse. A grid search over per-layer factors (hidden x guard) picks the
  pair whose greedy actions agree most with the reference simulator (nengo-cpu by default) on
  the recorded inputs; ties go to the factors closest to 1 (the unscaled mapping).
* ``timing`` — wall-clock latency per decision (all agents in one call) of the profile as
  configured, and the *modelled* energy per decision and agent
  (:mod:`~qnm_hw.hardware.neuromorphic.energy`: Loihi operation counts and the dense-CPU
  baseline; a model, not a measurement).
"""

from __future__ import annotations

import hashlib
import itertools
import time
from typing import Any

import numpy as np

from qnm_hw.core.errors import ConfigError
from qnm_hw.hardware.neuromorphic import load_backend
from qnm_hw.hardware.neuromorphic.energy import energy_per_decision
from qnm_hw.hardware.neuromorphic.spec import NetworkSpec


def network_digest(spec: NetworkSpec) -> str:
    """SHA-256 of a network's weights and sizes (names what a quantization was fitted on)."""
    h = hashlib.sha256()
    for a in (spec.w_hidden, spec.b_hidden, spec.w_out, spec.b_out):
        h.update(np.ascontiguousarray(a, dtype=np.float32).tobytes())
    h.update(repr((spec.n_in, spec.n_hidden, spec.n_out, spec.n_guard, spec.steps)).encode())
    return h.hexdigest()


def not_applicable(job: str, backend) -> str | None:
    """Why neuromorphic job ``job`` does not apply to ``backend``; None where it does.

    ``quantization`` fits the Loihi mapping's scale factors, so it applies to nengo-loihi
    profiles only; ``timing`` applies to every profile. ``--job all`` runs the jobs that apply.
    """
    if job == "quantization" and backend.profile.implementation != "nengo-loihi":
        return (
            f"the quantization job applies to nengo-loihi profiles (loihi-emu, loihi), not "
            f"{backend.name!r} ({backend.profile.implementation})"
        )
    return None


def network_summary(spec: NetworkSpec) -> dict[str, Any]:
    """What a job's record says of the network it ran: digest and sizes."""
    return {
        "sha256": network_digest(spec),
        "n_in": spec.n_in,
        "n_hidden": spec.n_hidden,
        "n_out": spec.n_out,
        "n_guard": spec.n_guard,
        "steps": spec.steps,
    }


def greedy(runner, x: np.ndarray) -> tuple[np.ndarray, list]:
    """Greedy actions for every row of ``x`` through a runner of ``runner.n_agents`` agents."""
    n = runner.n_agents
    out = np.empty(len(x), dtype=np.int64)
    decisions = []
    for start in range(0, len(x), n):
        chunk = x[start : start + n]
        pad = np.zeros((n, x.shape[1]), dtype=np.float32)
        pad[: len(chunk)] = chunk
        dec = runner.decide(pad)
        out[start : start + len(chunk)] = dec.actions[: len(chunk)]
        decisions.append(dec)
    return out, decisions


def quantization_job(
    backend, settings: dict[str, Any], spec: NetworkSpec, inputs: np.ndarray
) -> dict[str, Any]:
    """Grid search of per-layer scale factors for action agreement; see module docstring."""
    reason = not_applicable("quantization", backend)
    if reason is not None:
        raise ConfigError(f"{reason}; run --job timing instead")
    batch = int(settings.get("batch", 50))
    reference = load_backend(settings.get("reference", "nengo-cpu"))
    ref_runner = reference.build(spec, batch)
    try:
        ref_actions, _ = greedy(ref_runner, inputs)
    finally:
        ref_runner.close()
    hidden = [float(f) for f in settings.get("hidden_factors", [0.5, 0.75, 1.0, 1.5, 2.0])]
    guard = [float(f) for f in settings.get("guard_factors", [0.5, 1.0, 2.0])]
    if spec.guard is None:
        guard = [1.0]
    cls = type(backend)
    grid = []
    for fh, fg in itertools.product(hidden, guard):
        opts = backend.options.model_copy(
            update={"scale_factors": {"hidden": fh, "guard": fg}, "calibration": None}
        )
        runner = cls(backend.profile, opts).build(spec, batch)
        try:
            acts, _ = greedy(runner, inputs)
        finally:
            runner.close()
        grid.append({"hidden": fh, "guard": fg, "agreement": float(np.mean(acts == ref_actions))})
    best = max(
        grid,
        key=lambda g: (g["agreement"], -abs(np.log(g["hidden"])) - abs(np.log(g["guard"]))),
    )
    unscaled = next((g for g in grid if g["hidden"] == 1.0 and g["guard"] == 1.0), None)
    return {
        "settings": {**settings, "rows": int(len(inputs))},
        "raw": {"grid": grid},
        "results": {
            "scale_factors": {"hidden": best["hidden"], "guard": best["guard"]},
            "agreement": best["agreement"],
            "agreement_unscaled": None if unscaled is None else unscaled["agreement"],
            "reference": reference.name,
            "network": network_summary(spec),
        },
    }


def timing_job(
    backend, settings: dict[str, Any], spec: NetworkSpec, inputs: np.ndarray
) -> dict[str, Any]:
    """Latency per decision and modelled energy per decision for the profile."""
    n_agents = int(settings.get("n_agents", 4))
    decisions = int(settings.get("decisions", 50))
    t0 = time.perf_counter()
    runner = backend.build(spec, n_agents)
    build_s = time.perf_counter() - t0
    lat, e_chip, e_cpu = [], [], []
    try:
        runner.decide(np.zeros((n_agents, spec.n_in), dtype=np.float32))  # warm-up
        for i in range(decisions):
            start = (i * n_agents) % max(len(inputs) - n_agents + 1, 1)
            dec = runner.decide(inputs[start : start + n_agents])
            lat.append(dec.latency_ms)
            e_chip.append(float(energy_per_decision(dec, runner.spec, "loihi-14nm").mean()))
            e_cpu.append(float(energy_per_decision(dec, runner.spec, "dense-45nm").mean()))
    finally:
        runner.close()
    lat_a = np.asarray(lat)
    return {
        "settings": {**settings, "n_agents": n_agents, "decisions": decisions},
        "raw": {"latency_ms": lat_a.tolist()},
        "results": {
            "build_s": build_s,
            "latency_ms_median": float(np.median(lat_a)),
            "latency_ms_p90": float(np.percentile(lat_a, 90)),
            "latency_ms_per_agent": float(np.median(lat_a) / n_agents),
            "energy_j_per_decision_loihi_model": float(np.mean(e_chip)),
            "energy_j_per_decision_cpu_dense_model": float(np.mean(e_cpu)),
            "network": network_summary(spec),
            "energy_note": "modelled from operation counts (qnm_hw.hardware.neuromorphic.energy), "
            "not measured",
        },
    }
