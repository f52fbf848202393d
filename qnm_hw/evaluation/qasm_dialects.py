"""The planner circuit in the OpenQASM dialects other SDKs read (beside ``planner.qasm``).

``planner.qasm`` is self-contained OpenQASM 3 (every gate defined from ``U`` and ``ctrl @``),
which Qiskit and Amazon Braket run verbatim but Cirq and pytket do not read. Two more files:

* ``planner_stdgates.qasm``: OpenQASM 3 with ``include "stdgates.inc"``, in that file's ``h``,
  ``rz``, ``rx``, ``ry`` and ``cx`` only (no gate definitions), inputs named ``a_0`` ...
  (identifiers every lexer takes).
* ``planner.qasm2``: OpenQASM 2 with ``include "qelib1.inc"``: the whole circuit as one
  parametrised gate ``planner(a_0, ..., a_K)`` over qelib1's ``h``, ``rz``, ``rx``, ``ry`` and
  ``cx``, then a program that applies it with every angle 0 and measures. OpenQASM 2 has no
  inputs: a reader writes one agent's angles for one observation into that call (the angle
  order is the manifest's ``angle_map.angles.parameter_order``), e.g. for pytket (OpenQASM 2
  only) or Cirq. Amazon Braket's QPUs and SV1 may not run ``planner.qasm``'s ``ctrl @``/``U``
  definitions (its local simulator does): they take ``planner.qasm2`` bound, or
  ``planner_stdgates.qasm``, where the device supports those gates.
"""

from __future__ import annotations

from typing import Any

from qiskit import QuantumCircuit, qasm3, transpile
from qiskit.circuit import Parameter

#: qelib1.inc gates the OpenQASM 2 file is written in.
QASM2_GATES = ("h", "rz", "rx", "ry", "cx")


def _renamed(template: QuantumCircuit) -> tuple[QuantumCircuit, list[str]]:
    """The template with its parameters named ``a_0`` ... in their order, and the names."""
    names = [f"a_{i}" for i in range(template.num_parameters)]
    table = {p: Parameter(n) for p, n in zip(template.parameters, names, strict=True)}
    return template.assign_parameters(table), names


def planner_qasm_stdgates(template: Any) -> str:
    """OpenQASM 3 in the stdgates dialect (``include "stdgates.inc"``), inputs ``a_i``."""
    renamed, _ = _renamed(template)
    # In stdgates.inc's own gates only: qiskit would define rzz with names some lexers refuse.
    return qasm3.dumps(transpile(renamed, basis_gates=list(QASM2_GATES), optimization_level=0))


def planner_qasm2(template: Any) -> str:
    """OpenQASM 2: the circuit as the gate ``planner(a_0, ...)``, applied with zeros, measured."""
    renamed, names = _renamed(template)
    unitary = renamed.remove_final_measurements(inplace=False)
    flat = transpile(unitary, basis_gates=list(QASM2_GATES), optimization_level=0)
    n = flat.num_qubits
    body = []
    for inst in flat.data:
        op = inst.operation
        qubits = ",".join(f"q{flat.find_bit(q).index}" for q in inst.qubits)
        args = f"({', '.join(str(p) for p in op.params)})" if op.params else ""
        body.append(f"  {op.name}{args} {qubits};")
    wires = ",".join(f"q{i}" for i in range(n))
    return "\n".join(
        [
            "OPENQASM 2.0;",
            'include "qelib1.inc";',
            f"// qnm-hw planner: {n} qubits, {len(names)} angles. Replace the arguments of the",
            "// call below with one agent's angles (manifest angle_map.angles.parameter_order).",
            f"gate planner({', '.join(names)}) {wires} {{",
            *body,
            "}",
            f"qreg q[{n}];",
            f"creg c[{n}];",
            f"planner({', '.join('0' for _ in names)}) {', '.join(f'q[{i}]' for i in range(n))};",
            "measure q -> c;",
            "",
        ]
    )
