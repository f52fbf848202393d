"""M3 readout mitigation (mthree, optional extra ``m3``): the subspace solve of Nation et al.

``mthree.M3Mitigation.apply_correction`` solves ``A x = p`` only on the bitstrings that were
observed (and their Hamming neighbourhood), which scales to many measured qubits where the
tensored inverse's ``2^m`` vector does not. Its calibration here is *ours*: the per-qubit
matrices of the backend's hardware truth (``cals_from_matrices``; a calibration record's
measured ones once applied), so M3 and :class:`~.readout.Readout` correct the same model and
differ only in the solver. mthree's matrices use our convention, ``A[i, j] = P(read i | prep
j)``, with qubit 0 the rightmost bit (checked in ``tests/mitigation``: on every outcome
observed, M3 equals the tensored inverse to 1e-5).

Variance: the estimate ``c . x`` is linear in ``p`` to first order, ``c . A_S^{-1} p_S``; with
every outcome observed that is the tensored inverse's map, so the tensored ``M^{-T} c`` is used
for the variance of M3 too (an approximation when the subspace is a strict subset).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from qnm_hw.core.errors import BackendUnavailable, ValidationError
from qnm_hw.hardware.mitigation.readout import ReadoutMitigator
from qnm_hw.hardware.mitigation.technique import Corrector

if TYPE_CHECKING:
    from qnm_hw.hardware.quantum.backend import QuantumBackend

INSTALL_HINT = "pip install 'qnm-hw[m3]' (mthree)"


def _mthree():
    # Lazy: mthree is an optional extra (and its import builds Cython modules' state).
    try:
        import mthree
    except ImportError:
        raise BackendUnavailable(f"M3 mitigation needs mthree: {INSTALL_HINT}") from None
    return mthree


class M3Correction:
    """M3 for one circuit's measured physical qubits."""

    def __init__(self, confusions: Sequence[np.ndarray], measured_qubits: Sequence[int]) -> None:
        mthree = _mthree()
        self.qubits = [int(q) for q in measured_qubits]
        self.num_bits = len(self.qubits)
        self._mit = mthree.M3Mitigation()
        self._mit.cals_from_matrices([np.asarray(m, dtype=np.float32) for m in confusions])
        # The same model's tensored inverse: the variance map (module docstring).
        self._linear = ReadoutMitigator([confusions[q] for q in self.qubits])

    def quasi_probabilities(self, probs: np.ndarray) -> np.ndarray:
        """M3's quasi-probabilities ``[B, 2^m]`` of measured ``probs [B, 2^m]``."""
        p = np.atleast_2d(np.asarray(probs, dtype=np.float64))
        if p.shape[1] != 2**self.num_bits:
            raise ValidationError(
                f"probabilities must have shape [batch, {2**self.num_bits}], got {list(p.shape)}"
            )
        out = np.zeros_like(p)
        width = self.num_bits
        for b, row in enumerate(p):
            nz = np.flatnonzero(row > 0)
            if nz.size == 0:
                continue
            # mthree takes counts; probabilities scaled to a large integer-like total work too.
            counts = {format(int(i), f"0{width}b"): float(row[i]) for i in nz}
            quasi = self._mit.apply_correction(counts, self.qubits)
            for key, val in quasi.items():
                out[b, int(key, 2)] = float(val)
        return out

    def transform_diagonal(self, diag: np.ndarray) -> np.ndarray:
        """The tensored inverse's variance map (see module docstring)."""
        return self._linear.transform_diagonal(diag)


class M3(Corrector):
    """M3 readout mitigation on the backend's (calibrated) confusions (needs mthree)."""

    name = "m3"

    def correction(self, backend: QuantumBackend, measured_qubits: Sequence[int]) -> M3Correction:
        """An :class:`M3Correction` for the measured physical qubits."""
        if any(q < 0 for q in measured_qubits):
            raise ValidationError("every classical bit must be measured for M3 mitigation")
        n = backend.truth.num_qubits
        return M3Correction(backend.readout_confusions(range(n)), measured_qubits)
