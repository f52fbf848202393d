"""What every mitigation technique is: an object with the same verbs, stackable.

As in mitiq, techniques are applied to a circuit through an executor (here: a
:class:`~qnm_hw.hardware.quantum.backend.QuantumBackend`) with the same verbs whatever they do;
the verbs are the :class:`~.stack.Stack`'s (``Stack(Readout()).execute(...)``, or
``as_stack("readout+zne")``), so this module, which the techniques build on, imports nothing
of the stack (the package has no import circle: ``tests/test_layers.py``):

* ``execute(backend, circuit, observable, values, shots=...)``: a mitigated expectation value
  (an :class:`~.stack.ExpectationResult`, with raw value, variance, cost);
* ``execute_distribution(backend, circuit, values, shots=...)``: mitigated outcome
  distributions (a :class:`~.stack.DistributionResult`), the route the
  hybrid's plan sampling takes.

Two roles compose: a :class:`Corrector` maps each measured distribution to a corrected
(quasi-)distribution (readout: tensored inverse; M3: mthree's subspace solve), and
:class:`~.zne.ZNE` runs scaled circuits and extrapolates their values. A
:class:`~.stack.Stack` holds at most one of each (``Stack(Readout(), ZNE())``:
readout errors are not scaled by folding, so they are corrected first, per scaled circuit); a
single technique is a stack of one (:func:`~.stack.as_stack`).
"""

from __future__ import annotations

import abc
from collections.abc import Sequence
from typing import TYPE_CHECKING, ClassVar, Protocol

import numpy as np

if TYPE_CHECKING:
    from qnm_hw.hardware.quantum.backend import QuantumBackend


class Correction(Protocol):
    """A corrector bound to the physical qubits one circuit measures (bit 0 first)."""

    def quasi_probabilities(self, probs: np.ndarray) -> np.ndarray:
        """Corrected quasi-probabilities ``[B, 2^m]`` of measured ``probs [B, 2^m]``."""

    def transform_diagonal(self, diag: np.ndarray) -> np.ndarray:
        """``c'`` with ``c . correct(p) = c' . p`` (to first order): the variance map."""


class Technique(abc.ABC):
    """A mitigation technique (see module docstring)."""

    #: Short name used in configs, records and reports.
    name: ClassVar[str]

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


class Corrector(Technique):
    """A technique that corrects each measured distribution (readout error mitigation)."""

    @abc.abstractmethod
    def correction(self, backend: QuantumBackend, measured_qubits: Sequence[int]) -> Correction:
        """The correction for a circuit measuring ``measured_qubits`` (physical, bit 0 first)."""
