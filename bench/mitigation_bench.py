"""Cost of a mitigated expectation value on aer-noisy: readout, M3, ZNE, readout+ZNE vs raw.

One agent's QAOA planner circuit with its plan cost as a diagonal observable, a budget of 500
shots (ZNE splits it across its scale factors, so every row spends the same shots). The
peer is the raw (unmitigated) estimate; the ratio is raw time / mitigated time (below 1: the
mitigation's cost factor). Circuits, shots and the standard error of each come from the
technique's :class:`~qnm_hw.hardware.mitigation.stack.ExpectationResult`.
"""

from __future__ import annotations

import numpy as np
import torch

from bench.common import median_time, save_result
from qnm_hw.hardware.mitigation import as_stack
from qnm_hw.hardware.quantum import load_backend
from qnm_hw.hybrid.planner import QAOAPlanner

SHOTS = 500


def main() -> None:
    """Time raw and mitigated expectations and save them with their circuit/shot counts."""
    torch.set_num_threads(1)
    from bench.quantum_bench import observations

    planner = QAOAPlanner(n_agents=10)
    inp = planner.prepare(observations())
    angles = planner.angles(inp)[:1]
    observable = inp.costs[0]
    noisy = load_backend("aer-noisy")

    def run(mitigation):
        return as_stack(mitigation).execute(
            noisy, planner.template, observable, angles, shots=SHOTS
        )

    t_raw = median_time(lambda: run(()), repeats=7)
    rows = []
    for mitigation in (("readout",), ("m3",), ("zne",), ("readout", "zne")):
        res = run(mitigation)
        t = median_time(lambda m=mitigation: run(m), repeats=7)
        rows.append(
            {
                "case": f"expectation with {'+'.join(mitigation)} ({int(res.circuits)} circuits, "
                f"{int(res.shots)} shots, std error {float(np.mean(res.std_error)):.3f})",
                "ours": t * 1e3,
                "peer": t_raw * 1e3,
                "peer_name": "raw expectation, 1 circuit",
                "ratio": t_raw / t,
                "unit": "ms",
            }
        )
    for r in rows:
        print(f"{r['case']:75s} {r['ours']:8.2f} ms  raw {r['peer']:7.2f} ms")
    save_result("mitigation", rows, shots=SHOTS)


if __name__ == "__main__":
    main()
