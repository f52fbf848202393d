"""Energy per decision: a *model* from operation counts and per-operation energies.

Not a measurement. Use it to compare orders of magnitude, and label it as a model wherever it is
shown.

``loihi``: the spiking network on Loihi 1 (event-driven). Per decision and agent::

    E = E_synop * synops + E_neuron * neuron_updates + E_spike * spikes
    E = E_synop * synops + E_neuron * neuron_updates + E_spike * spikes + E_host
    synops         = hidden_spikes * n_out + guard_spikes * (guard targets per neuron, 1)
    neuron_updates = (n_hidden + n_out + n_guard) * steps
    spikes         = hidden + guard + output spikes (one spike message each)
    E_host         = the input projection W_hidden x (and W_guard x), computed once per decision
                     as dense MACs at the cpu_dense cost and written as compartment biases —
                     the mapping loihi-emu uses (input_path="host", default); with
                     input_path="chip" it is instead nnz(W_hidden) synaptic ops per step (the
                     input as a held current delivered through synapses every step).

Constants: Davies et al., "Loihi: A Neuromorphic Manycore Processor with On-Chip Learning",
IEEE Micro 38(1):82-99, 2018, Table 2 (14 nm): energy per synaptic spike operation (minimum)
23.6 pJ; energy per neuron update (active) 81 pJ; within-tile spike energy 1.7 pJ. (Quoted from
the table; the minimum synop energy makes this a lower bound on the synaptic part.)

``cpu_dense``: the same layers evaluated once per decision as a dense network in 32-bit float
(the conventional baseline)::

    E = macs * (E_fmul + E_fadd) + macs * E_sram_read      # each MAC reads its weight
    macs = n_in * n_hidden + n_hidden * n_out + n_in * n_guard + n_guard * n_out

Constants: M. Horowitz, "Computing's energy problem (and what we can do about it)", ISSCC 2014
(45 nm, 0.9 V): 32-bit float multiply 3.7 pJ, add 0.9 pJ; 64-bit read from an 8 KB SRAM 10 pJ,
so 5 pJ for a 32-bit word. DRAM traffic (1.3-2.6 nJ per 64 bits) is left out: the weights of this
small network fit in cache, so this too is a lower bound.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from qnm_hw.core.errors import ValidationError
from qnm_hw.hardware.neuromorphic.backend import Decision
from qnm_hw.hardware.neuromorphic.spec import NetworkSpec

PJ = 1e-12

#: Per-operation energies in joules, with their sources (see module docstring).
ENERGY_CONSTANTS: dict[str, dict[str, float | str]] = {
    "loihi": {
        "synop": 23.6 * PJ,
        "neuron_update": 81.0 * PJ,
        "spike": 1.7 * PJ,
        "source": "Davies et al. 2018, IEEE Micro 38(1):82-99, Table 2 (Loihi, 14 nm)",
    },
    "cpu_dense": {
        "fmul32": 3.7 * PJ,
        "fadd32": 0.9 * PJ,
        "sram_read32": 5.0 * PJ,
        "source": "Horowitz 2014, ISSCC (45 nm, 0.9 V); 32-bit SRAM read = half of 64-bit 10 pJ",
    },
}


def operation_counts(decision: Decision, spec: NetworkSpec) -> dict[str, np.ndarray]:
    """Per-agent operation counts of a decision (see module docstring)."""
    out_spikes = decision.spike_counts.sum(axis=1).astype(np.float64)
    hidden = decision.hidden_spikes.astype(np.float64)
    guard = decision.guard_spikes.astype(np.float64)
    fan_guard = 0.0
    if spec.guard is not None:
        fan_guard = float(np.count_nonzero(spec.guard.w_out)) / max(spec.n_guard, 1)
    n = len(out_spikes)
    return {
        "synops": hidden * spec.n_out + guard * fan_guard,
        "input_synops": np.full(n, float(np.count_nonzero(spec.w_hidden)) * spec.steps),
        "input_macs": np.full(n, float(spec.n_in * (spec.n_hidden + spec.n_guard))),
        "neuron_updates": np.full(
            n, (spec.n_hidden + spec.n_out + spec.n_guard) * spec.steps, float
        ),
        "spikes": hidden + guard + out_spikes,
        "dense_macs": np.full(
            n,
            spec.n_in * spec.n_hidden
            + spec.n_hidden * spec.n_out
            + spec.n_guard * (spec.n_in + spec.n_out),
            float,
        ),
    }


def energy_per_decision(
    decision: Decision,
    spec: NetworkSpec,
    hardware: Literal["loihi", "cpu_dense"] = "loihi",
    *,
    input_path: Literal["host", "chip"] = "host",
) -> np.ndarray:
    """Modelled energy of one decision, joules, per agent (``[n_agents]``)."""
    ops = operation_counts(decision, spec)
    k = ENERGY_CONSTANTS["cpu_dense"]
    mac = k["fmul32"] + k["fadd32"] + k["sram_read32"]
    if hardware == "loihi":
        c = ENERGY_CONSTANTS["loihi"]
        e = (
            c["synop"] * ops["synops"]
            + c["neuron_update"] * ops["neuron_updates"]
            + c["spike"] * ops["spikes"]
        )
        if input_path == "host":
            return e + mac * ops["input_macs"]
        if input_path == "chip":
            return e + c["synop"] * ops["input_synops"]
        raise ValidationError(f"input_path must be 'host' or 'chip', got {input_path!r}")
    if hardware == "cpu_dense":
        return ops["dense_macs"] * mac
    raise ValidationError(f"hardware must be 'loihi' or 'cpu_dense', got {hardware!r}")
