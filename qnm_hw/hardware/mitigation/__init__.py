"""Error mitigation: techniques as objects with the same verbs, stackable (as mitiq's).

* :class:`Readout`: tensored per-qubit confusion-matrix inversion (:class:`ReadoutMitigator`),
  projected back to a valid distribution.
* :class:`M3`: mthree's subspace solve on the same confusions (optional extra ``m3``).
* :class:`ZNE`: mitiq gate folding, level-0 compile on the fixed layout, shots split across the
  scale factors, extrapolation order chosen by variance.
* :class:`Stack`: a corrector and/or ZNE; :func:`as_stack` builds one from names.

Every technique has ``execute(backend, circuit, observable, values, shots=...)`` ->
:class:`ExpectationResult` and ``execute_distribution(backend, circuit, values, shots=...)`` ->
:class:`DistributionResult`: one route (:mod:`.stack`) for expectation values and for the
planner's plan distributions; ``Stack()`` (or ``as_stack(())``) is the unmitigated estimate.
"""

from qnm_hw.hardware.mitigation.m3 import M3
from qnm_hw.hardware.mitigation.readout import Readout, ReadoutMitigator, project_to_simplex
from qnm_hw.hardware.mitigation.stack import (
    TECHNIQUES,
    DistributionResult,
    ExpectationResult,
    Stack,
    as_stack,
)
from qnm_hw.hardware.mitigation.technique import Corrector, Technique
from qnm_hw.hardware.mitigation.zne import ZNE, extrapolation_weights

__all__ = [
    "M3",
    "TECHNIQUES",
    "ZNE",
    "Corrector",
    "DistributionResult",
    "ExpectationResult",
    "Readout",
    "ReadoutMitigator",
    "Stack",
    "Technique",
    "as_stack",
    "extrapolation_weights",
    "project_to_simplex",
]
