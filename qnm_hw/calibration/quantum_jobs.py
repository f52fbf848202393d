"""Quantum calibration jobs: ``readout``, ``gates`` and ``mitigation``.

Every job builds its circuits directly on the device's physical qubits (ISA circuits: only the
Target's own instructions, so nothing is optimised away) and runs them through the backend seam
(:meth:`QuantumBackend.run_compiled`, one job per call), so the same code calibrates Aer, a fake
device in IBM Runtime's local testing mode, or a real device.

Every job measures the **qubits in use** (:func:`qubits_in_use`): the ``qubits`` setting, else
every qubit of a device of at most :data:`ALL_QUBITS_UP_TO` qubits, else the physical qubits
the backend's noise-adaptive layout gives a ``width``-qubit line (the planner's 6 by default).
Circuits stay ISA circuits on the whole device but measure only those qubits: measuring all of
FakeTorino's 133 made the outcome space 2^133 (Aer asked for 2^64 MB).

* ``readout`` — prepare-and-measure: all-0, all-1 and one circuit per qubit with only that
  qubit in 1. Per qubit, every shot where it was prepared in 0 (resp. 1) is pooled, giving
  ``P(read 1 | 0)`` and ``P(read 0 | 1)`` with binomial standard errors: the tensored confusion
  model. For a small qubit set (``correlated_qubits``, <= 6) all ``2^k`` basis states are
  prepared too, giving the full correlated matrix.
* ``gates`` — a cheap echo estimator instead of randomised benchmarking (qiskit-experiments
  0.14.2 installs beside numpy 1.26 but bypasses this backend seam and its compile path, and
  costs minutes per qubit): ``m`` repetitions of a self-inverse gate sequence (``sx`` x 4k is
  the identity; ``cx``/``ecr``/``cz`` x 2k too) from ``|0...0>``, the survival probability fitted
  with ``A lambda^m + B`` (``A``, ``B`` absorb state preparation and readout), and the error per
  gate of a depolarising channel with that decay, ``r = (d - 1)(1 - lambda) / d``. Under Aer's
  device noise model (depolarising + thermal relaxation, scaled so the gate error equals the
  Target's) ``r`` recovers the Target's error. Limitation: coherent errors that cancel over an
  echo are invisible (RB's random Cliffords would twirl them).
* ``mitigation`` — known-answer circuits (GHZ with a phase: ``<Z..Z> = 1``,
  ``<X..X> = cos(phi)``; small QAOA circuits with their exact ``<sum Z_i Z_i+1>``) run with
  every strategy of :data:`STRATEGIES` (raw, readout, M3, ZNE, readout+ZNE, M3+ZNE) at each
  shot budget (the *total* shots of one estimate: ZNE splits it across its scale factors, so
  strategies compare at equal cost), ``repetitions`` times; per strategy the record keeps
  bias, variance and RMSE, and recommends the lowest-RMSE strategy for each budget
  (:func:`~qnm_hw.calibration.recommend.recommend`).
"""

from __future__ import annotations

import importlib.util
from typing import Any

import numpy as np
from qiskit import QuantumCircuit
from qiskit.circuit import Parameter
from qiskit.quantum_info import SparsePauliOp, Statevector
from scipy.optimize import curve_fit

from qnm_hw.core.errors import ConfigError
from qnm_hw.hardware.mitigation import ZNE, Stack, as_stack
from qnm_hw.hardware.quantum.ansatz import qaoa_ansatz
from qnm_hw.hardware.quantum.backend import QuantumBackend
from qnm_hw.hardware.quantum.truth import two_qubit_gate

#: The strategies the mitigation job compares (names as ``Stack.name``).
STRATEGIES = ("raw", "readout", "m3", "zne", "readout+zne", "m3+zne")
#: Devices up to this size are calibrated on every qubit; larger ones on the qubits in use.
ALL_QUBITS_UP_TO = 16


def qubits_in_use(backend: QuantumBackend, settings: dict[str, Any]) -> list[int]:
    """The physical qubits a job measures (module docstring)."""
    n = backend.truth.num_qubits
    given = settings.get("qubits")
    if given is not None:
        qubits = [int(q) for q in given]
        if not qubits or len(set(qubits)) != len(qubits) or any(not 0 <= q < n for q in qubits):
            raise ConfigError(f"qubits {given} must be distinct qubit indices in 0..{n - 1}")
        return qubits
    if n <= ALL_QUBITS_UP_TO:
        return list(range(n))
    width = int(settings.get("width", 6))
    line = QuantumCircuit(width)
    for i in range(width - 1):
        line.cx(i, i + 1)
    return sorted(backend.compile(line).measured_qubits)


def _edges(backend: QuantumBackend, qubits: list[int]) -> list[tuple[int, int]]:
    if backend.truth.ideal or backend.target.build_coupling_map() is None:
        raise ConfigError(
            "the device has no coupling map (an ideal simulator): nothing to calibrate"
        )
    inside = set(qubits)
    return [e for e in backend.truth.edges() if e[0] in inside and e[1] in inside]


def _run(backend, circuits: list[QuantumCircuit], shots: int) -> list[np.ndarray]:
    items = [(c, np.zeros((1, 0))) for c in circuits]
    return [c[0] for c in backend.run_compiled(items, [shots] * len(items))]


def _measure_circuit(n: int, qubits: list[int], prepared: list[int]) -> QuantumCircuit:
    qc = QuantumCircuit(n, len(qubits))
    for q, bit in zip(qubits, prepared, strict=True):
        if bit:
            qc.x(q)
    for i, q in enumerate(qubits):
        qc.measure(q, i)
    return qc


# ----------------------------------------------------------------------------------- readout
def readout_job(backend: QuantumBackend, settings: dict[str, Any]) -> dict[str, Any]:
    """Tensored (and optionally correlated) readout confusion matrices; see module docstring."""
    n = backend.target.num_qubits
    qubits = qubits_in_use(backend, settings)
    k = len(qubits)
    shots = int(settings["shots"])
    preps = [[0] * k, [1] * k] + [[int(i == j) for i in range(k)] for j in range(k)]
    counts = _run(backend, [_measure_circuit(n, qubits, p) for p in preps], shots)
    outcomes = np.arange(2**k)
    n0, r0, n1, r1 = (np.zeros(k) for _ in range(4))
    raw = []
    for prep, c in zip(preps, counts, strict=True):
        raw.append({"prepared": prep, "counts": {int(o): int(c[o]) for o in np.flatnonzero(c)}})
        ones = np.array([c[(outcomes >> i) & 1 == 1].sum() for i in range(k)], dtype=float)
        p = np.array(prep, dtype=bool)
        n0 += np.where(~p, shots, 0)
        r0 += np.where(~p, ones, 0)
        n1 += np.where(p, shots, 0)
        r1 += np.where(p, shots - ones, 0)
    a, b = r0 / n0, r1 / n1  # P(read 1 | 0), P(read 0 | 1), per qubit in ``qubits`` order
    results: dict[str, Any] = {
        "qubits": qubits,
        "readout_confusion": [[[1 - a[i], b[i]], [a[i], 1 - b[i]]] for i in range(k)],
        "p1_given_0": a.tolist(),
        "p0_given_1": b.tolist(),
        "stderr_p1_given_0": np.sqrt(a * (1 - a) / n0).tolist(),
        "stderr_p0_given_1": np.sqrt(b * (1 - b) / n1).tolist(),
        "shots_prepared_0": n0.tolist(),
        "shots_prepared_1": n1.tolist(),
        "correlated_readout": _correlated(backend, settings, shots),
    }
    return {"settings": {"shots": shots, **settings}, "raw": raw, "results": results}


def _correlated(backend: QuantumBackend, settings: dict[str, Any], shots: int) -> list[dict]:
    """Full ``2^k x 2^k`` confusion matrices of the ``correlated_qubits`` sets (k <= 6)."""
    n = backend.target.num_qubits
    out = []
    for group in settings.get("correlated_qubits", []):
        group = [int(q) for q in group]
        if not 1 <= len(group) <= 6 or any(not 0 <= q < n for q in group):
            raise ConfigError(f"correlated_qubits {group} must be 1..6 qubits of 0..{n - 1}")
        k = len(group)
        states = [[(j >> i) & 1 for i in range(k)] for j in range(2**k)]
        cc = _run(backend, [_measure_circuit(n, group, s) for s in states], shots)
        matrix = np.stack([c / shots for c in cc], axis=1)  # column j = prepared state j
        out.append({"qubits": group, "matrix": matrix.tolist(), "shots": shots})
    return out


# ------------------------------------------------------------------------------------- gates
def fit_decay(lengths: np.ndarray, p: np.ndarray, d: int) -> dict[str, float]:
    """Fit ``p(m) = A lambda^m + B``; the error per gate ``(d-1)(1-lambda)/d`` and its stderr."""

    def model(m, a, lam, b):
        return a * lam**m + b

    b0 = 1.0 / d
    p0 = (max(p[0] - b0, 1e-3), 0.99, b0)
    try:
        popt, pcov = curve_fit(
            model, lengths, p, p0=p0, bounds=([0.0, 0.0, 0.0], [1.0, 1.0, 1.0]), maxfev=20000
        )
        lam, lam_err = float(popt[1]), float(np.sqrt(max(pcov[1, 1], 0.0)))
    except (RuntimeError, ValueError):
        lam, lam_err = 1.0, float("inf")
    if not np.isfinite(lam_err):
        lam_err = 1.0
    scale = (d - 1) / d
    return {
        "error": float(np.clip(scale * (1 - lam), 0.0, 1.0)),
        "stderr": float(min(scale * lam_err, 1.0)),
        "decay": lam,
    }


def gates_job(backend: QuantumBackend, settings: dict[str, Any]) -> dict[str, Any]:
    """Per-qubit ``sx`` and per-edge two-qubit gate errors by echo decay; see module docstring."""
    target = backend.target
    n = target.num_qubits
    qubits = qubits_in_use(backend, settings)
    shots = int(settings["shots"])
    l1 = np.array(settings["single_qubit_lengths"], dtype=int)
    l2 = np.array(settings["two_qubit_lengths"], dtype=int)
    if np.any(l1 % 4) or np.any(l2 % 2):
        raise ConfigError(
            "gates job: single_qubit_lengths must be multiples of 4 (sx^4 = I) and "
            "two_qubit_lengths even (the two-qubit gate is self-inverse)"
        )
    if "sx" not in target.operation_names:
        raise ConfigError("gates job: the device has no 'sx' gate to characterise")
    gate2 = two_qubit_gate(target)
    edges = _edges(backend, qubits)
    circuits, index = [], []
    for q in qubits:
        for m in l1:
            qc = QuantumCircuit(n, 1)
            for _ in range(int(m)):
                qc.sx(q)
            qc.measure(q, 0)
            circuits.append(qc)
            index.append(("q", q, int(m)))
    if gate2 is not None:
        op = target.operation_from_name(gate2)
        for a, b in edges:
            qargs = (a, b) if (a, b) in target[gate2] else (b, a)
            for m in l2:
                qc = QuantumCircuit(n, 2)
                for _ in range(int(m)):
                    qc.append(op, list(qargs))
                qc.measure(a, 0)
                qc.measure(b, 1)
                circuits.append(qc)
                index.append(("e", (a, b), int(m)))
    counts = _run(backend, circuits, shots)
    survival: dict[Any, list[float]] = {}
    for (kind, key, _m), c in zip(index, counts, strict=True):
        survival.setdefault((kind, key), []).append(float(c[0] / shots))
    sx_err, sx_se, raw_q = [], [], {}
    for q in qubits:
        p = np.array(survival[("q", q)])
        fit = fit_decay(l1.astype(float), p, 2)
        sx_err.append(fit["error"])
        sx_se.append(fit["stderr"])
        raw_q[str(q)] = p.tolist()
    gate_errors: dict[str, Any] = {"sx": sx_err}
    if "x" in target.operation_names:
        gate_errors["x"] = list(sx_err)  # x is one calibrated pulse like sx on these devices
    e_err, e_se, raw_e = {}, {}, {}
    if gate2 is not None:
        for a, b in edges:
            p = np.array(survival[("e", (a, b))])
            fit = fit_decay(l2.astype(float), p, 4)
            e_err[f"{a}-{b}"] = fit["error"]
            e_se[f"{a}-{b}"] = fit["stderr"]
            raw_e[f"{a}-{b}"] = p.tolist()
        gate_errors[gate2] = e_err
    return {
        "settings": {**settings, "two_qubit_gate": gate2},
        "raw": {"single_qubit_survival": raw_q, "two_qubit_survival": raw_e},
        "results": {
            "qubits": qubits,
            "gate_errors": gate_errors,
            "stderr": {"sx": sx_se, gate2 or "two_qubit": e_se},
            "estimator": "echo decay A lambda^m + B, r = (d-1)(1-lambda)/d",
        },
    }


# -------------------------------------------------------------------------------- mitigation
def ghz_circuit(k: int) -> QuantumCircuit:
    """k-qubit GHZ state with a phase ``phi`` on qubit 0 (``<X..X> = cos phi``, ``<Z..Z> = 1``)."""
    phi = Parameter("phi")
    qc = QuantumCircuit(k, name=f"ghz{k}")
    qc.h(0)
    for i in range(k - 1):
        qc.cx(i, i + 1)
    qc.rz(phi, 0)
    return qc


def known_answer_circuits(settings: dict[str, Any]) -> list[dict[str, Any]]:
    """The mitigation job's circuits with exact expectation values."""
    rng = np.random.default_rng(int(settings.get("seed", 0)))
    out = []
    for k in settings.get("ghz_sizes", [4]):
        k = int(k)
        if k % 2:
            raise ConfigError("ghz_sizes must be even (Z..Z parity of GHZ is 1 for even sizes)")
        qc = ghz_circuit(k)
        for phi in settings.get("ghz_phases", [0.0]):
            out.append(
                {
                    "name": f"ghz{k}-Z-phi{phi:.3f}",
                    "circuit": qc,
                    "values": [float(phi)],
                    "observable": SparsePauliOp("Z" * k),
                    "exact": 1.0,
                }
            )
            out.append(
                {
                    "name": f"ghz{k}-X-phi{phi:.3f}",
                    "circuit": qc,
                    "values": [float(phi)],
                    "observable": SparsePauliOp("X" * k),
                    "exact": float(np.cos(phi)),
                }
            )

    nq = int(settings.get("qaoa_qubits", 4))
    template = qaoa_ansatz(nq, 1).template
    obs = SparsePauliOp.from_sparse_list([("ZZ", [i, i + 1], 1.0) for i in range(nq - 1)], nq)
    for j in range(int(settings.get("qaoa_instances", 1))):
        vals = rng.uniform(0.2, 1.2, template.num_parameters)
        exact = float(np.real(Statevector(template.assign_parameters(vals)).expectation_value(obs)))
        out.append(
            {
                "name": f"qaoa{nq}-{j}",
                "circuit": template,
                "values": vals.tolist(),
                "observable": obs,
                "exact": exact,
            }
        )
    return out


def job_strategies(settings: dict[str, Any]) -> dict[str, Stack]:
    """The stacks the mitigation job compares (M3 ones only where mthree is installed)."""
    zne = ZNE.from_settings(dict(settings.get("zne", {})))
    out = {}
    for name in settings.get("strategies", STRATEGIES):
        if name not in STRATEGIES:
            raise ConfigError(f"mitigation job: unknown strategy {name!r}; known: {STRATEGIES}")
        if "m3" in name and importlib.util.find_spec("mthree") is None:
            continue  # the optional extra is not installed: the record says which ran
        parts = [zne if t == "zne" else t for t in name.split("+") if t != "raw"]
        out[name] = Stack(*(p if isinstance(p, ZNE) else as_stack(p) for p in parts))
    return out


def _strategy_errors(
    backend: QuantumBackend, stack: Stack, cases: list[dict[str, Any]], shots: int, reps: int
) -> tuple[list[np.ndarray], list[float], list[list[float]]]:
    """Per case: the ``reps`` estimates' errors, the mean analytic variance, the estimates."""
    errs, analytic, values = [], [], []
    for case in cases:
        vals = np.tile(np.asarray(case["values"], dtype=float), (reps, 1))
        res = stack.execute(backend, case["circuit"], case["observable"], vals, shots=shots)
        errs.append(np.asarray(res.value, dtype=float) - case["exact"])
        analytic.append(float(np.mean(res.variance)))
        values.append(np.asarray(res.value, dtype=float).tolist())
    return errs, analytic, values


def _summary(errs: list[np.ndarray], analytic: list[float]) -> dict[str, float]:
    return {
        "rmse": float(np.sqrt(np.mean([np.mean(e**2) for e in errs]))),
        "bias": float(np.mean([abs(np.mean(e)) for e in errs])),
        "variance": float(np.mean([np.var(e, ddof=1) if len(e) > 1 else 0.0 for e in errs])),
        "analytic_variance": float(np.mean(analytic)),
    }


def mitigation_job(backend: QuantumBackend, settings: dict[str, Any]) -> dict[str, Any]:
    """RMSE, bias and variance of each strategy per shot budget; the recommendation for each."""
    reps = int(settings.get("repetitions", 8))
    budgets = [int(s) for s in settings.get("shot_budgets") or [backend.default_shots]]
    cases = known_answer_circuits(settings)
    stacks = job_strategies(settings)
    budget_rows, raw = [], []
    for shots in budgets:
        strategies = {}
        for name, stack in stacks.items():
            errs, analytic, values = _strategy_errors(backend, stack, cases, shots, reps)
            strategies[name] = _summary(errs, analytic)
            raw += [
                {
                    "shots": shots,
                    "strategy": name,
                    "case": c["name"],
                    "exact": c["exact"],
                    "values": v,
                }
                for c, v in zip(cases, values, strict=True)
            ]
        best = min(strategies, key=lambda k: (strategies[k]["rmse"], len(stacks[k].names)))
        budget_rows.append(
            {"shots": shots, "strategies": strategies, "recommended": list(stacks[best].names)}
        )
    zne = ZNE.from_settings(dict(settings.get("zne", {})))
    return {
        "settings": {
            **settings,
            "shot_budgets": budgets,
            "repetitions": reps,
            "zne": zne.settings(),
            "strategies": list(stacks),
            "cases": [{"name": c["name"], "exact": c["exact"]} for c in cases],
        },
        "raw": raw,
        "results": {"budgets": budget_rows},
    }
