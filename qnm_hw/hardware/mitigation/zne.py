"""Zero-noise extrapolation: mitiq folding, level-0 compile on the fixed layout, budget split.

The circuit is first compiled normally (optimisation level 3, noise-adaptive layout). Each bound
ISA circuit is then folded by mitiq (``fold_gates_at_random``, seeded, or ``fold_global``) at the
scale factors, and the folded circuit is compiled again at **optimisation level 0 with the
trivial layout** on the same Target: it already sits on the chosen physical qubits, so only
basis translation runs (level >= 1 would cancel ``G G^dagger G`` back to ``G`` and ZNE would
silently do nothing).

The estimator is linear in the scaled values, ``E_0 = sum_j w_j E_j`` (``w``: the least-squares
polynomial of ``order`` evaluated at 0, mitiq's ``PolyFactory.extrapolate``), so its variance is
``sum_j w_j^2 sigma_j^2 / n_j``. Three things make it pay where it can:

* **shot allocation**: a budget of ``N`` shots is *split* across the scale factors, not spent
  at each, with ``n_j`` proportional to ``|w_j|`` (the minimiser of that variance for equal
  ``sigma_j`` under ``sum n_j = N``): its variance is ``(sum |w_j|)^2 sigma^2 / N``, against
  ``sum w_j^2 sigma^2 / n`` at ``n`` shots per scale; with the default scales (1, 3, 5) and
  order 2 that is 12.3 vs 15.7 times one run at equal total shots, and for order 1 3.4 vs 4.4;
* **extrapolation chosen by variance** (``extrapolation = "auto"``): per estimate, the order
  ``k`` with the least estimated MSE, ``Var_k + max(0, (E_k - E_K)^2 - Var(E_k - E_K))`` (the
  highest order ``K`` as the least-biased reference, its noise subtracted from the squared gap);
* **readout-mitigated inputs**: in a stack with a corrector each scaled distribution is
  readout-corrected first (folding does not scale readout error).

Default scale factors are the odd integers (1, 3, 5): every gate is folded whole, so the noise
scales exactly; at even or fractional factors a random subset of gates is folded and, on a
circuit of a few gates, the realised noise scale varies from draw to draw (measured on aer-noisy
GHZ-4, 400k shots: scale 2 gave 0.951, 0.942 and 0.920 in three draws, and readout+ZNE(1, 2, 3)
landed 0.07 further from the exact 1 than readout alone; with (1, 3, 5) it is within 0.004).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from qiskit import ClassicalRegister, QuantumCircuit
from qiskit.transpiler import Target, generate_preset_pass_manager

from qnm_hw.core.errors import ValidationError
from qnm_hw.hardware.mitigation.technique import Technique


def extrapolation_weights(scale_factors: Sequence[float], order: int) -> np.ndarray:
    """``w`` with ``E_0 = w . E`` for the least-squares polynomial fit evaluated at 0."""
    s = np.asarray(scale_factors, dtype=np.float64)
    if order >= len(s):
        raise ValidationError(f"ZNE order {order} needs more than {order} scale factors")
    vander = s[:, None] ** np.arange(order + 1)[None, :]
    return np.linalg.pinv(vander)[0]


def split_measurements(isa: QuantumCircuit) -> tuple[QuantumCircuit, list[int]]:
    """The ISA circuit without its final measurements, and the qubit measured into each bit."""
    measured = [-1] * isa.num_clbits
    for inst in isa.data:
        if inst.operation.name == "measure":
            measured[isa.find_bit(inst.clbits[0]).index] = isa.find_bit(inst.qubits[0]).index
    body = isa.remove_final_measurements(inplace=False)
    return body, measured


def fold(body: QuantumCircuit, scale: float, method: str, seed: int) -> QuantumCircuit:
    """Fold a measurement-free circuit by ``scale`` with mitiq (returns a Qiskit circuit)."""
    # mitiq imports Cirq (~2 s); only ZNE needs it.
    from mitiq.zne.scaling import fold_gates_at_random, fold_global

    if method == "gates_at_random":
        return fold_gates_at_random(body, scale, seed=seed)
    if method == "global":
        return fold_global(body, scale)
    raise ValidationError(f"unknown ZNE folding {method!r}; use 'gates_at_random' or 'global'")


class FoldedCompiler:
    """Compiles folded circuits at level 0 on a fixed (trivial: already physical) layout."""

    def __init__(self, target: Target) -> None:
        self.target = target
        self._pm = generate_preset_pass_manager(
            optimization_level=0,
            target=target,
            initial_layout=list(range(target.num_qubits)),
        )

    def compile(self, folded: QuantumCircuit, measured: Sequence[int]) -> QuantumCircuit:
        """Add the measurements back on the same physical qubits and translate to the basis."""
        out = folded.copy()
        if out.num_qubits != self.target.num_qubits:
            raise ValidationError(
                f"folded circuit has {out.num_qubits} qubits, the Target {self.target.num_qubits}"
            )
        creg = ClassicalRegister(len(measured), "meas")
        out.add_register(creg)
        for bit, q in enumerate(measured):
            out.measure(q, creg[bit])
        return self._pm.run(out)


def folded_circuits(
    isa: QuantumCircuit,
    compiler: FoldedCompiler,
    scale_factors: Sequence[float],
    method: str,
    seed: int,
) -> list[QuantumCircuit]:
    """The bound ISA circuit at every scale factor, folded and recompiled (one per scale)."""
    body, measured = split_measurements(isa)
    if any(q < 0 for q in measured):
        raise ValidationError("ZNE needs every classical bit measured at the end of the circuit")
    out = []
    for j, scale in enumerate(scale_factors):
        folded = fold(body, float(scale), method, seed + 7919 * j)
        out.append(compiler.compile(folded, measured))
    return out


def allocate_shots(weights: np.ndarray, budget: int) -> list[int]:
    """Split ``budget`` shots across scales, ``n_j`` proportional to ``|w_j|``, each >= 1."""
    k = len(weights)
    if budget < k:
        raise ValidationError(f"ZNE over {k} scale factors needs a budget of >= {k} shots")
    share = np.abs(np.asarray(weights, dtype=np.float64))
    share = share / share.sum() if share.sum() > 0 else np.full(k, 1.0 / k)
    raw = 1 + share * (budget - k)  # one each, the rest by weight (largest remainder)
    out = np.floor(raw).astype(int)
    rest = budget - int(out.sum())
    order = np.argsort(-(raw - out))
    out[order[:rest]] += 1
    return [int(x) for x in out]


def choose_order(
    values: np.ndarray, variances: np.ndarray, scale_factors: Sequence[float], orders: Sequence[int]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per row, the extrapolation order of least estimated MSE (module docstring).

    Args:
        values: ``[B, S]`` values at each scale factor.
        variances: ``[B, S]`` their variances.
        scale_factors: The ``S`` scale factors.
        orders: Candidate polynomial orders (ascending); the last is the bias reference.

    Returns:
        ``(value [B], variance [B], order [B])``.
    """
    w = np.stack([extrapolation_weights(scale_factors, k) for k in orders])  # [K, S]
    est = values @ w.T  # [B, K]
    var = variances @ (w**2).T
    ref = len(orders) - 1
    gap_var = variances @ ((w - w[ref]) ** 2).T
    bias2 = np.maximum((est - est[:, ref : ref + 1]) ** 2 - gap_var, 0.0)
    pick = np.argmin(var + bias2, axis=1)  # ties go to the lower order
    rows = np.arange(values.shape[0])
    return est[rows, pick], var[rows, pick], np.asarray(orders)[pick]


class ZNE(Technique):
    """Zero-noise extrapolation (see module docstring).

    Args:
        scale_factors: Noise scale factors (>= 1, distinct, at least 2; the first is 1).
        extrapolation: ``"auto"`` (order chosen per estimate by variance) or a fixed
            polynomial order (``len(scale_factors) - 1`` is Richardson extrapolation).
        allocation: ``"weighted"`` (``n_j`` proportional to ``|w_j|``) or ``"equal"``.
        fold: mitiq folding: ``gates_at_random`` (seeded from the backend) or ``global``.
    """

    name = "zne"

    def __init__(
        self,
        scale_factors: Sequence[float] = (1.0, 3.0, 5.0),
        extrapolation: str | int = "auto",
        allocation: str = "weighted",
        fold: str = "gates_at_random",
    ) -> None:
        s = tuple(float(x) for x in scale_factors)
        if len(s) < 2 or any(f < 1.0 for f in s) or len(set(s)) != len(s) or s[0] != 1.0:
            raise ValidationError(
                "ZNE scale_factors must be >= 2 distinct values >= 1, starting with 1.0"
            )
        if extrapolation != "auto" and (
            isinstance(extrapolation, bool)
            or not isinstance(extrapolation, int)
            or not 1 <= extrapolation < len(s)
        ):
            raise ValidationError(
                f"ZNE extrapolation must be 'auto' or an order in 1..{len(s) - 1}"
            )
        if allocation not in ("weighted", "equal"):
            raise ValidationError("ZNE allocation must be 'weighted' or 'equal'")
        if fold not in ("gates_at_random", "global"):
            raise ValidationError("ZNE fold must be 'gates_at_random' or 'global'")
        self.scale_factors = s
        self.extrapolation = extrapolation
        self.allocation = allocation
        self.fold = fold

    @property
    def orders(self) -> tuple[int, ...]:
        """Candidate extrapolation orders."""
        if self.extrapolation == "auto":
            return tuple(range(1, len(self.scale_factors)))
        return (int(self.extrapolation),)

    def settings(self) -> dict[str, object]:
        """JSON-able settings (kept in a mitigation record; :meth:`from_settings` reads them)."""
        return {
            "scale_factors": list(self.scale_factors),
            "extrapolation": self.extrapolation,
            "allocation": self.allocation,
            "fold": self.fold,
        }

    @classmethod
    def from_settings(cls, settings: dict[str, object]) -> ZNE:
        """The ZNE of :meth:`settings` output (unknown keys refused)."""
        bad = set(settings) - {"scale_factors", "extrapolation", "allocation", "fold"}
        if bad:
            raise ValidationError(f"unknown ZNE settings {sorted(bad)}")
        return cls(**settings)  # type: ignore[arg-type]

    def shots_per_scale(self, budget: int) -> list[int]:
        """How a budget of ``budget`` shots is split across the scale factors."""
        if self.allocation == "equal":
            k = len(self.scale_factors)
            return allocate_shots(np.ones(k), budget)
        return allocate_shots(extrapolation_weights(self.scale_factors, self.orders[0]), budget)

    def combine(
        self, values: np.ndarray, variances: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Extrapolate ``[B, S]`` scaled values: ``(value [B], variance [B], order [B])``."""
        return choose_order(values, variances, self.scale_factors, self.orders)

    def combine_distributions(self, probs: np.ndarray) -> np.ndarray:
        """Extrapolate ``[B, S, d]`` scaled distributions outcome by outcome (lowest order)."""
        w = extrapolation_weights(self.scale_factors, self.orders[0])
        return np.einsum("s,bsd->bd", w, probs)

    def __repr__(self) -> str:
        return (
            f"ZNE(scale_factors={self.scale_factors}, extrapolation={self.extrapolation!r}, "
            f"allocation={self.allocation!r}, fold={self.fold!r})"
        )
