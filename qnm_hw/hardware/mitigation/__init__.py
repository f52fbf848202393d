"""Error mitigation, composable like mitiq's techniques: ``zne(readout(executor))``.

* :class:`ReadoutMitigator`: tensored per-qubit confusion-matrix inversion, projected back to a
  valid distribution.
* :mod:`.zne`: mitiq gate folding, level-0 compile on the fixed layout, polynomial
  extrapolation to zero noise.
* :func:`estimate_expectation` / :class:`ExpectationResult`: both stacked over one backend job,
  with raw and mitigated values, variances and the circuits and shots spent. Backends expose it
  as ``backend.expectation_result(circuit, observable, values, shots=..., mitigation=(...))``.
"""

from qnm_hw.hardware.mitigation.readout import ReadoutMitigator, project_to_simplex
from qnm_hw.hardware.mitigation.stack import ExpectationResult, estimate_expectation
from qnm_hw.hardware.mitigation.zne import ZNEConfig, extrapolate, extrapolation_weights

__all__ = [
    "ExpectationResult",
    "ReadoutMitigator",
    "ZNEConfig",
    "estimate_expectation",
    "extrapolate",
    "extrapolation_weights",
    "project_to_simplex",
]
