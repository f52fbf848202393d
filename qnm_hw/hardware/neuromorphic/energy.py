"""Modelled energy per decision: operation counts times per-operation energies, per node.

Not a measurement: every figure from this module is *modelled* and is labelled so wherever it
is shown. Comparisons are made at **one technology node** (45 nm); the Loihi figure (14 nm) is
reported beside them, separately, and never compared with a 45 nm figure.

**45 nm** (M. Horowitz, "Computing's energy problem (and what we can do about it)", ISSCC 2014,
45 nm, 0.9 V): 32-bit float add 0.9 pJ, multiply 3.7 pJ; 64-bit read from an 8 KB SRAM 10 pJ,
so 5 pJ per 32-bit word. DRAM is left out (these networks fit in cache): a lower bound.

* ``dense-45nm``: a dense float network of the spiking network's shape (same inputs, the same
  128 hidden units, the same guard) with the same outputs: one value per action, ``n_actions``
  (a dense network needs no population of output neurons per action), evaluated once per
  decision; each MAC is a multiply, an add and a weight read::

      E = macs * (E_fmul + E_fadd + E_read)
      macs = n_in * n_hidden + n_hidden * n_actions + n_in * n_guard + n_guard * n_actions

* ``snn-45nm``: the spiking network evaluated event-driven in the same 45 nm logic. The input
  projection ``W_hidden x`` (and ``W_guard x``) is computed once per decision as dense MACs and
  held as a bias current (the mapping loihi-emu uses); a synaptic event is an add plus a
  weight read; a LIF neuron update is one multiply (leak), two adds (input, threshold compare),
  a state read and a state write (charged as two 32-bit SRAM accesses)::

      E = input_macs * E_mac + synops * (E_fadd + E_read)
          + neuron_updates * (E_fmul + 2 E_fadd + 2 E_read)
      synops         = hidden_spikes * n_out + guard_spikes * (guard targets per neuron)
      neuron_updates = (n_hidden + n_out + n_guard) * steps

* the planner's **classical** cost (:func:`planner_ops`), counted from the code that runs per
  decision and agent (a select or compare counts as an add, a divide or square root as a multiply,
  an ``exp`` as one multiply: a lower bound). Every step: plan scoring
  (:func:`~qnm_hw.hybrid.plans.plan_risk` 17 adds per plan; :func:`~qnm_hw.hybrid.plans.plan_costs`
  19 multiplies and 26 adds per plan; 12 multiplies and 35 adds per agent for the danger per
  direction, the speed and the preferred height); the plan prior
  :func:`~qnm_hw.hybrid.plans.plan_prior` (a masked softmax: 3 multiplies and 3 adds per plan); the
  cost projection onto the QAOA terms (standardise: 2 multiplies and 4 adds per plan; then
  ``n_terms * n_plans`` MACs, each reading the +-1 term table); the angle map (``n_angles``
  multiplies for the Jacobian, ``n_angles * n_params`` MACs of the dense einsum, each with a
  read). Every ``replan_every`` steps, the classical side of sampling: ``shots`` histogram adds;
  normalise, mask, renormalise (3 multiplies, 2 adds per plan); the CDF, the compare and the count
  (3 adds per plan); the draw (1 multiply); the prior's best plan, the failover (1 add per plan).
  At the paper's QAOA (64 plans, 11 terms, 34 angles, 24 parameters, 500 shots, replan every 5):
  3,151.6 multiplies, 4,931.8 adds and 1,520 reads per decision and agent, 23.7 nJ. Not counted:
  turning the plan into an action and the rule-based action prior (the fusion), the circuit itself
  (a QPU's energy, outside this model) and its simulation, readout mitigation's solve, the exact
  statevector behind the KL gauge (a diagnostic) and all learning updates (as for the networks).

**14 nm, Loihi** (``loihi-14nm``; Davies et al., "Loihi: A Neuromorphic Manycore Processor with
On-Chip Learning", IEEE Micro 38(1):82-99, 2018, Table 2): synaptic spike operation (minimum)
23.6 pJ, neuron update (active) 81 pJ, within-tile spike 1.7 pJ::

    E = E_synop * synops + E_neuron * neuron_updates + E_spike * spikes
    spikes = hidden + guard + output spikes

with the input on chip as ``nnz(W_hidden)`` synaptic ops per step (the input delivered as a
held current through synapses every step). No 14 nm dense or planner figure exists in these
sources, so nothing is compared at 14 nm.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from qnm_hw.core.errors import ValidationError
from qnm_hw.hardware.neuromorphic.backend import Decision
from qnm_hw.hardware.neuromorphic.spec import NetworkSpec

PJ = 1e-12

#: Per-operation energies in joules per technology node, with their sources (module docstring).
ENERGY_CONSTANTS: dict[str, dict[str, float | str]] = {
    "45nm": {
        "fadd32": 0.9 * PJ,
        "fmul32": 3.7 * PJ,
        "sram_read32": 5.0 * PJ,
        "source": "Horowitz 2014, ISSCC (45 nm, 0.9 V); 32-bit SRAM read = half of 64-bit 10 pJ",
    },
    "14nm-loihi": {
        "synop": 23.6 * PJ,
        "neuron_update": 81.0 * PJ,
        "spike": 1.7 * PJ,
        "source": "Davies et al. 2018, IEEE Micro 38(1):82-99, Table 2 (Loihi, 14 nm)",
    },
}

Hardware = Literal["snn-45nm", "dense-45nm", "loihi-14nm"]

#: Plan scoring, counted from plan_risk + plan_costs: (multiplies, adds) per plan, per agent.
SCORE_OPS_PER_PLAN = (19, 17 + 26)
SCORE_OPS_PER_AGENT = (12, 35)
#: plan_prior's masked softmax: (multiplies, adds) per plan.
PRIOR_OPS_PER_PLAN = (3, 3)


def _k45(name: str) -> float:
    return float(ENERGY_CONSTANTS["45nm"][name])


def mac_energy_j() -> float:
    """One 32-bit float MAC with its weight read at 45 nm (J)."""
    return _k45("fmul32") + _k45("fadd32") + _k45("sram_read32")


def dense_energy_j(macs: float) -> float:
    """Modelled 45 nm energy (J) of ``macs`` dense float MACs, each reading its weight."""
    return float(macs * mac_energy_j())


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
            + spec.n_hidden * spec.n_actions
            + spec.n_guard * (spec.n_in + spec.n_actions),
            float,
        ),
    }


def energy_per_decision(
    decision: Decision, spec: NetworkSpec, hardware: Hardware = "snn-45nm"
) -> np.ndarray:
    """Modelled energy of one decision of the network, joules, per agent (``[n_agents]``)."""
    ops = operation_counts(decision, spec)
    if hardware == "snn-45nm":
        update = _k45("fmul32") + 2 * _k45("fadd32") + 2 * _k45("sram_read32")
        return (
            ops["input_macs"] * mac_energy_j()
            + ops["synops"] * (_k45("fadd32") + _k45("sram_read32"))
            + ops["neuron_updates"] * update
        )
    if hardware == "dense-45nm":
        return ops["dense_macs"] * mac_energy_j()
    if hardware == "loihi-14nm":
        c = ENERGY_CONSTANTS["14nm-loihi"]
        return (
            c["synop"] * (ops["synops"] + ops["input_synops"])
            + c["neuron_update"] * ops["neuron_updates"]
            + c["spike"] * ops["spikes"]
        )
    raise ValidationError(
        f"hardware must be 'snn-45nm', 'dense-45nm' or 'loihi-14nm', got {hardware!r}"
    )


def planner_ops(
    n_plans: int, n_terms: int, n_angles: int, n_params: int, shots: int, replan_every: int
) -> dict[str, float]:
    """Classical operations of the planner per decision and agent (module docstring).

    Returns:
        ``{"muls", "adds", "reads"}``: float multiplies, adds/compares and 32-bit SRAM reads,
        with the sampling part divided by ``replan_every``.
    """
    if min(n_plans, n_terms, n_angles, n_params, replan_every) < 1 or shots < 0:
        raise ValidationError("planner_ops needs positive sizes and replan_every, shots >= 0")
    (plan_m, plan_a), (agent_m, agent_a) = SCORE_OPS_PER_PLAN, SCORE_OPS_PER_AGENT
    plan_m, plan_a = plan_m + PRIOR_OPS_PER_PLAN[0], plan_a + PRIOR_OPS_PER_PLAN[1]
    proj = n_terms * n_plans
    jac = n_angles * n_params
    muls = plan_m * n_plans + agent_m + 2 * n_plans + proj + n_terms + n_angles + jac
    adds = plan_a * n_plans + agent_a + 4 * n_plans + proj + jac
    sample_m = 3 * n_plans + 1
    sample_a = shots + 2 * n_plans + 3 * n_plans + n_plans
    return {
        "muls": muls + sample_m / replan_every,
        "adds": adds + sample_a / replan_every,
        "reads": float(proj + jac),
    }


def planner_energy_j(ops: dict[str, float]) -> float:
    """Modelled 45 nm energy (J) of :func:`planner_ops`' counts."""
    return (
        ops["muls"] * _k45("fmul32")
        + ops["adds"] * _k45("fadd32")
        + ops["reads"] * _k45("sram_read32")
    )
