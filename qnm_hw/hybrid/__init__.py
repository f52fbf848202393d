"""The hybrid quantum-neuromorphic agent, in one package (docs/layout.md).

The public API, what the layers above (evaluation, cli) may use; everything else here is the
hybrid's own:

* :class:`HybridPolicy` (:mod:`.policy`): the trained policy without its learner, bound to
  backends with :meth:`HybridPolicy.on`; :class:`PortablePolicy`, the promise export and the
  port check rely on, and :func:`portable`.
* :class:`HybridCTDE` (:mod:`.algorithm`): the learner (the paper's Algorithm 1), which owns a
  policy; :func:`learner_config`, its spiking-DQN settings for a run config.
* The planner and its plans (:mod:`.planner`, :mod:`.plans`): :func:`make_planner`,
  :class:`QuantumPlanner`, :func:`mask_distribution`, :func:`plan_features`, ``N_PLANS``,
  ``PLAN_FEATURE_DIM``; the bundle's angle map (:func:`angle_map_spec`, :mod:`.angle_map`).
* :func:`observation_split` (:mod:`.split`): which observation fields the network and the
  planner read (``[quantum] observation``).
* :class:`PriorRollouts` (:mod:`.workload`): the calibration workload of a run's network.
* The hybrid's settings (:mod:`.config`): :class:`QuantumConfig`, :class:`NeuroConfig`,
  :class:`SafetyConfig` (its keys of the shared tables), :data:`ABLATIONS`,
  :data:`DECISION_ABLATIONS`, :func:`check_decision_ablations`, :func:`ablation_overrides`,
  :data:`SAFETY_OFF`, and :func:`quantum_of`, :func:`neuro_of`, :func:`safety_of` (a run
  config's table as the hybrid's model, typed).

Names load on first use (PEP 562), so importing a constant does not load Qiskit and torch.
"""

from __future__ import annotations

import importlib
from typing import Any

_PUBLIC = {
    "HybridPolicy": "policy",
    "PortablePolicy": "policy",
    "portable": "policy",
    "HybridCTDE": "algorithm",
    "learner_config": "algorithm",
    "QuantumPlanner": "planner",
    "make_planner": "planner",
    "mask_distribution": "planner",
    "N_PLANS": "plans",
    "PLAN_FEATURE_DIM": "plans",
    "plan_features": "plans",
    "angle_map_spec": "angle_map",
    "observation_split": "split",
    "PriorRollouts": "workload",
    "recorded_inputs": "workload",
    "QuantumConfig": "config",
    "NeuroConfig": "config",
    "SafetyConfig": "config",
    "ABLATIONS": "config",
    "DECISION_ABLATIONS": "config",
    "check_decision_ablations": "config",
    "ablation_overrides": "config",
    "SAFETY_OFF": "config",
    "quantum_of": "config",
    "neuro_of": "config",
    "safety_of": "config",
}
__all__ = sorted(_PUBLIC)


def __getattr__(name: str) -> Any:
    if name not in _PUBLIC:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{_PUBLIC[name]}"), name)


def __dir__() -> list[str]:
    return __all__
