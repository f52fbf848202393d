"""The ``mitigation`` job: every mitigation strategy's error on known-answer circuits.

Known-answer circuits (GHZ with a phase: ``<Z..Z> = 1``, ``<X..X> = cos(phi)``; small QAOA
circuits with their exact ``<sum Z_i Z_i+1>``) run with every strategy of :data:`STRATEGIES`
(raw, readout, M3, ZNE, readout+ZNE, M3+ZNE) at each shot budget (the *total* shots of one
estimate: ZNE splits it across its scale factors, so strategies compare at equal cost),
``repetitions`` times, with the record measured so far applied (as a run will mitigate). Per
strategy the record keeps bias, variance and RMSE, and recommends the lowest-RMSE strategy for
each budget (:func:`~qnm_hw.calibration.recommend.recommend`, ``mitigation = "auto"``).
"""

from __future__ import annotations

import importlib.util
from typing import Annotated, Any, ClassVar, Literal

import numpy as np
from pydantic import Field
from qiskit import QuantumCircuit
from qiskit.circuit import Parameter
from qiskit.quantum_info import SparsePauliOp, Statevector

from qnm_hw.calibration.base import CalibrationJob, JobContext, JobResult, JobTable, Results
from qnm_hw.core.config import Section
from qnm_hw.core.errors import ConfigError, ValidationError
from qnm_hw.hardware.mitigation import ZNE, Stack, as_stack
from qnm_hw.hardware.quantum.ansatz import qaoa_ansatz
from qnm_hw.hardware.quantum.backend import QuantumBackend
from qnm_hw.hardware.record_schema import MitigationBudget, QuantumRecord

#: The strategies the mitigation job compares (names as ``Stack.name``).
STRATEGIES = ("raw", "readout", "m3", "zne", "readout+zne", "m3+zne")

Count = Annotated[int, Field(ge=1, le=10_000_000, strict=True)]
NonNegInt = Annotated[int, Field(ge=0, le=10_000_000, strict=True)]


class ZNESettings(Section):
    """The ZNE every ZNE strategy of the mitigation job uses (:class:`ZNE`'s arguments)."""

    scale_factors: list[Annotated[float, Field(ge=1.0, le=100.0)]] = [1.0, 3.0, 5.0]
    extrapolation: Literal["auto"] | Annotated[int, Field(ge=1, le=10, strict=True)] = "auto"
    allocation: Literal["weighted", "equal"] = "weighted"
    fold: Literal["gates_at_random", "global"] = "gates_at_random"


class MitigationSettings(Section):
    """``mitigation``: the known-answer circuits and the shot budgets compared."""

    shot_budgets: list[Count] | None = None  # empty or unset: the profile's shots
    repetitions: Count = 8
    ghz_sizes: list[Count] = [4]
    ghz_phases: list[float] = [0.0]
    qaoa_qubits: Count = 4
    qaoa_instances: Count = 1
    seed: NonNegInt = 0
    zne: ZNESettings = ZNESettings()
    strategies: list[Literal["raw", "readout", "m3", "zne", "readout+zne", "m3+zne"]] | None = None


class MitigationResults(Results):
    """Per shot budget: every strategy's RMSE, bias and variance, and the recommendation."""

    budgets: list[MitigationBudget]


def ghz_circuit(k: int) -> QuantumCircuit:
    """k-qubit GHZ state with a phase ``phi`` on qubit 0 (``<X..X> = cos phi``, ``<Z..Z> = 1``)."""
    phi = Parameter("phi")
    qc = QuantumCircuit(k, name=f"ghz{k}")
    qc.h(0)
    for i in range(k - 1):
        qc.cx(i, i + 1)
    qc.rz(phi, 0)
    return qc


def _ghz_cases(settings: MitigationSettings) -> list[dict[str, Any]]:
    out = []
    for k in settings.ghz_sizes:
        if k % 2:
            raise ConfigError("ghz_sizes must be even (Z..Z parity of GHZ is 1 for even sizes)")
        qc = ghz_circuit(k)
        for phi in settings.ghz_phases:
            for pauli, exact in (("Z", 1.0), ("X", float(np.cos(phi)))):
                out.append(
                    {
                        "name": f"ghz{k}-{pauli}-phi{phi:.3f}",
                        "circuit": qc,
                        "values": [float(phi)],
                        "observable": SparsePauliOp(pauli * k),
                        "exact": exact,
                    }
                )
    return out


def known_answer_circuits(settings: MitigationSettings) -> list[dict[str, Any]]:
    """The mitigation job's circuits with exact expectation values."""
    rng = np.random.default_rng(settings.seed)
    out = _ghz_cases(settings)
    nq = settings.qaoa_qubits
    template = qaoa_ansatz(nq, 1).template
    obs = SparsePauliOp.from_sparse_list([("ZZ", [i, i + 1], 1.0) for i in range(nq - 1)], nq)
    for j in range(settings.qaoa_instances):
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


def _zne(settings: MitigationSettings) -> ZNE:
    """The job's ZNE, from the ZNE settings as given (ZNE's own defaults for the rest)."""
    return ZNE.from_settings(settings.zne.model_dump(exclude_unset=True))


def job_strategies(settings: MitigationSettings) -> dict[str, Stack]:
    """The stacks the mitigation job compares (M3 ones only where mthree is installed)."""
    zne = _zne(settings)
    names = STRATEGIES if settings.strategies is None else settings.strategies
    out = {}
    for name in names:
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


def _scores(errs: list[np.ndarray], analytic: list[float]) -> dict[str, float]:
    return {
        "rmse": float(np.sqrt(np.mean([np.mean(e**2) for e in errs]))),
        "bias": float(np.mean([abs(np.mean(e)) for e in errs])),
        "variance": float(np.mean([np.var(e, ddof=1) if len(e) > 1 else 0.0 for e in errs])),
        "analytic_variance": float(np.mean(analytic)),
    }


class MitigationJob(CalibrationJob):
    """RMSE, bias and variance of each strategy per shot budget; the recommendation for each."""

    name = "mitigation"
    kind = "quantum"
    description = "every mitigation strategy on known-answer circuits at each shot budget"
    order = 30  # mitigates with what readout and gates measured
    Settings: ClassVar[type[Section]] = MitigationSettings

    def check(self, settings: MitigationSettings) -> None:
        """The ZNE's own consistency (distinct factors, 1 first...), which the model cannot say."""
        try:
            job_strategies(settings)
        except ValidationError as err:
            raise ConfigError(str(err)) from None

    def run(
        self,
        backend: QuantumBackend,
        settings: MitigationSettings,
        record: QuantumRecord,
        context: JobContext,
    ) -> JobResult:
        """Every strategy at every budget, with the record so far applied (module docstring)."""
        backend.apply_record(record)  # mitigate with what was measured, as a run will
        reps = settings.repetitions
        budgets = list(settings.shot_budgets or [backend.default_shots])
        cases = known_answer_circuits(settings)
        stacks = job_strategies(settings)
        rows, raw = [], []
        for shots in budgets:
            strategies = {}
            for name, stack in stacks.items():
                errs, analytic, values = _strategy_errors(backend, stack, cases, shots, reps)
                strategies[name] = _scores(errs, analytic)
                raw += [
                    {"shots": shots, "strategy": name, "case": c["name"], "exact": c["exact"]}
                    | {"values": v}
                    for c, v in zip(cases, values, strict=True)
                ]
            best = min(strategies, key=lambda k: (strategies[k]["rmse"], len(stacks[k].names)))
            rows.append(
                {"shots": shots, "strategies": strategies, "recommended": list(stacks[best].names)}
            )
        ran = {
            **settings.model_dump(exclude_unset=True),
            "shot_budgets": budgets,
            "repetitions": reps,
            "zne": _zne(settings).settings(),
            "strategies": list(stacks),
            "cases": [{"name": c["name"], "exact": c["exact"]} for c in cases],
        }
        return JobResult(ran, raw, MitigationResults(budgets=rows))

    def merge(self, record: QuantumRecord, result: JobResult) -> QuantumRecord:
        """Nothing of the device: the job's entry (the runner adds it) is what ``auto`` reads."""
        return record

    def summary(self, result: JobResult) -> str:
        """``SHOTS shots -> STRATEGY`` per budget."""
        res = result.results
        assert isinstance(res, MitigationResults)
        return "; ".join(
            f"{b.shots} shots -> {'+'.join(b.recommended) or 'none'}" for b in res.budgets
        )

    def table(self, result: JobResult) -> JobTable:
        """RMSE per shot budget and strategy, the lowest in bold (README's table)."""
        res = result.results
        assert isinstance(res, MitigationResults)
        names = list(res.budgets[0].strategies)
        rows, bold = [], set()
        for i, b in enumerate(res.budgets):
            s = b.strategies
            best = min(names, key=lambda k: s[k].rmse)  # type: ignore[index]
            bold.add((i, 1 + names.index(best)))
            cells = [f"{s[k].rmse:.4f}" for k in names]  # type: ignore[index]
            rows.append([str(b.shots), *cells, "+".join(b.recommended) or "raw"])
        return JobTable(
            "mitigation: RMSE per shot budget (lowest in bold)",
            ["shots", *names, "auto"],
            rows,
            bold,
        )
