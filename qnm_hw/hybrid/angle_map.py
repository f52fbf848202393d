"""The planner's observation -> angle map as data, for a bundle that needs no qnm-hw code.

A bundle's ``planner.qasm`` has one ``input float[64]`` per gate angle; binding them for an
observation took qnm-hw's code (plan costs, the Walsh projection, the angle Jacobian). This
module writes that map down as plain data (:func:`angle_map_spec`, the manifest's
``angle_map`` section), in the order a reimplementation evaluates it:

1. ``observation``: the fields read, as ``[start, stop)`` slices of the observation vector;
   ``cost_observation``: which of them the cost sees (``[quantum] observation = "split"``,
   :mod:`qnm_hw.hybrid.split`: ``C``, with the ``risk``, ``near`` and ``feasible`` it uses, is
   computed with every field outside ``fields`` set to 0; the mask of ``distribution`` is
   ``feasible`` of the whole observation);
2. ``plans``: per plan ``z``, the tables the cost uses (``dx``, ``dy``, ``caution``,
   ``altitude_target``) and the direction order of the proximity fields;
3. ``risk``, ``feasible``, ``cost``: each a formula over those tables and fields, with every
   constant it uses (weights, threshold, dead band) as a number;
4. ``features``: standardise the 64 costs, multiply by ``walsh_matrix`` (``[terms, 64]``,
   already divided by 64), keep the first ``num_features``;
5. ``angles``: ``angle[k] = sum over jacobian[k] of scale * feature[f] * theta[p]`` (feature
   ``-1`` means 1), for the agent's ``theta`` in ``planner.json`` (``params[agent]``), bound
   to the OpenQASM inputs named in ``parameter_order``;
6. ``distribution``: the circuit's outcome probabilities (qubit ``q`` = bit ``q`` of ``z``),
   masked to the feasible plans and renormalised (uniform over the feasible set when their
   mass is below ``fallback_below``).

The formulas are text (a reimplementation transcribes them; every number they use is data
here); ``tests/evaluation/port/test_bundle_braket.py`` does exactly that with numpy alone and
runs ``planner.qasm`` verbatim in Amazon Braket's simulator.
"""

from __future__ import annotations

from typing import Any

from qnm_hw.env.layout import DIRECTIONS, OBS_DIM, OBS_LAYOUT
from qnm_hw.hardware.quantum.ansatz import cost_terms, term_signs
from qnm_hw.hybrid.planner import QuantumPlanner
from qnm_hw.hybrid.plans import (
    PLAN_ALT_TARGET,
    PLAN_CAUTION,
    PLAN_DX,
    PLAN_DY,
    SAFETY_THRESHOLD,
)

ANGLE_MAP_FORMAT = "qnm-hw-angle-map"
#: 2: ``cost_observation`` (the observation split); a version 1 map is version 2's ``full``.
ANGLE_MAP_VERSION = 2
#: The observation fields the plan cost reads.
FIELDS = (
    "obstacle_proximity",
    "agent_proximity",
    "nofly_proximity",
    "velocity",
    "target_direction",
    "coverage_local",
    "position",
)


def _slices() -> dict[str, list[int]]:
    return {name: [OBS_LAYOUT[name].start, OBS_LAYOUT[name].stop] for name in FIELDS}


def _formulas() -> dict[str, Any]:
    """The cost pipeline (mirrors :func:`qnm_hw.hybrid.plans.plan_costs`) as formulas + numbers."""
    return {
        "risk": {
            "danger[d]": "max(obstacle_proximity[d], agent_proximity[d], "
            "min(1, nofly_proximity[d] + 0.25) if nofly_proximity[d] > 0 else 0)",
            "horizontal[z]": "max(danger['x+'] if dx[z] > 0, danger['x-'] if dx[z] < 0, "
            "danger['y+'] if dy[z] > 0, danger['y-'] if dy[z] < 0, 0)",
            "vertical[z]": "danger['z+'] if altitude_target[z] - position[2] > dead_band "
            "else danger['z-'] if altitude_target[z] - position[2] < -dead_band else 0",
            "risk[z]": "max(horizontal[z], vertical[z])",
            "dead_band": 0.08,
        },
        "feasible": {
            "feasible[z]": "risk[z] < threshold; if no plan is feasible: "
            "risk[z] <= min(risk) + 1e-12",
            "threshold": SAFETY_THRESHOLD,
        },
        "cost": {
            "speed": "norm(velocity) / sqrt(3)",
            "u_target[z]": "dx[z] * target_direction[0] + dy[z] * target_direction[1]",
            "u_coverage[z]": "(max(dx[z], 0) * coverage_local[0] + max(-dx[z], 0) * "
            "coverage_local[1] + max(dy[z], 0) * coverage_local[2] + max(-dy[z], 0) * "
            "coverage_local[3]) / (|dx[z]| + |dy[z]|)",
            "preferred": "clip(position[2] + 0.5 * target_direction[2], min(altitude_targets), "
            "max(altitude_targets))",
            "near": "1 if max(risk) >= 0.4 else 0",
            "C[z]": "safety * risk[z] * (1 - 0.5 caution[z]) + speed_w * speed * "
            "(1 - caution[z]) - (target * u_target[z] + coverage * u_coverage[z]) * "
            "(1 - 0.4 caution[z]) + altitude * |altitude_target[z] - preferred| + prior * "
            "(caution[z] != near) + infeasible_penalty * (not feasible[z])",
        },
    }


def angle_map_spec(planner: QuantumPlanner) -> dict[str, Any]:
    """The manifest's ``angle_map`` section for ``planner`` (see module docstring)."""
    cfg = planner.config
    ansatz = planner.ansatz
    n = ansatz.num_qubits
    weights = dict(vars(cfg.cost_weights))
    weights["speed_w"] = weights.pop("speed")
    formulas = _formulas()
    formulas["cost"]["weights"] = weights
    return {
        "format": ANGLE_MAP_FORMAT,
        "format_version": ANGLE_MAP_VERSION,
        "observation": {"dim": OBS_DIM, "fields": _slices()},
        "cost_observation": _cost_observation(planner),
        "plans": {
            "count": 2**n,
            "bit_order": "plan z = outcome integer, qubit q is bit q (Qiskit order)",
            "dx": PLAN_DX.tolist(),
            "dy": PLAN_DY.tolist(),
            "caution": PLAN_CAUTION.astype(int).tolist(),
            "altitude_target": PLAN_ALT_TARGET.tolist(),
            "altitude_targets": sorted(set(PLAN_ALT_TARGET.tolist())),
            "directions": list(DIRECTIONS),
        },
        **formulas,
        "features": {
            "standardise": "Cn = (C - mean(C)) / (std(C) if std(C) > 1e-9 else 1), std with ddof 0",
            "terms": [list(t) for t in cost_terms(n)],
            "walsh_matrix": (term_signs(n) / 2**n).tolist(),
            "features": "walsh_matrix @ Cn, first num_features",
            "num_features": ansatz.num_features,
        },
        "angles": {
            "ansatz": ansatz.name,
            "num_angles": ansatz.num_angles,
            "num_params": ansatz.num_params,
            "jacobian": [[list(t) for t in terms] for terms in ansatz.jac_terms],
            "parameter_order": [p.name for p in ansatz.template.parameters],
            "qasm_inputs": [_qasm_input(p.name) for p in ansatz.template.parameters],
            "theta": "planner.json params[agent] (num_params floats)",
        },
        "distribution": {
            "masked": bool(cfg.mask),
            "rule": "pi[z] = p[z] * feasible[z] / sum(p * feasible); uniform over feasible "
            "plans if that sum <= fallback_below",
            "fallback_below": 1e-12,
        },
    }


def _cost_observation(planner: QuantumPlanner) -> dict[str, Any]:
    """Which observation fields the cost reads (the split), and the rule that applies it."""
    split = planner.split
    return {
        "mode": split.mode,
        "fields": [name for name in FIELDS if name in split.planner_fields],
        "rule": "C, with the risk, near and feasible it uses, is computed on the observation "
        "with every field not in fields set to 0; the feasible of distribution (the mask) on "
        "the whole observation",
    }


def _qasm_input(name: str) -> str:
    """The OpenQASM 3 input name qiskit.qasm3 gives parameter ``name`` (``a[3]`` -> ``_a_3_``)."""
    return "_" + name.replace("[", "_").replace("]", "_")
