"""Reliability as the paper defines it: Robust Return and Policy Deviation under perturbations.

``qnm-hw robustness --run DIR --perturb SPEC ...`` evaluates a trained run's newest checkpoint
nominally and under each condition of each sweep (:func:`.runner.robustness`), and writes
``robustness.json``, ``robustness.md`` and ``robustness.png``. The pieces:
:mod:`.perturbations` (the typed kinds and the SPEC syntax), :mod:`.perceive` (observation
perturbations and the nominal twin), :mod:`.attack` (FGSM/PGD and the black-box search),
:mod:`.hardware` (hardware perturbations as backend profiles), :mod:`.evaluate` (the episodes),
:mod:`.metrics` (the paired intervals), :mod:`.report` (the files) and :mod:`.runner` (all of
it for a run). This module itself holds only the kinds and the SPEC syntax, so a bad SPEC is
refused before torch, Qiskit or Nengo are imported. ``compare --robustness
SPEC`` runs the same evaluation on every run of a comparison
(:mod:`qnm_hw.evaluation.compare`).
"""

from qnm_hw.evaluation.robustness.perturbations import (
    DEFAULT_SPECS,
    KINDS,
    Condition,
    Perturbation,
    Sweep,
    parse_spec,
)

__all__ = ["DEFAULT_SPECS", "KINDS", "Condition", "Perturbation", "Sweep", "parse_spec"]
