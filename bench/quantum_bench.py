"""Quantum planner benchmark: one decision step and one gradient of 10 agents, 6 qubits, p = 2.

Measured in one run, on the same machine and settings:

* decision step (500 shots): naive loop (build + transpile + run each agent's circuit) vs our
  Aer path (one PUB of [10, 34] angles on a template compiled once) vs Aer's own floor (one
  ``AerSimulator.run`` of the pre-transpiled template with all parameter binds, timed directly)
  vs our batched statevector engine (torch, the training path; numpy, the limit);
* gradient (24 parameters x 10 agents): naive parameter-shift loop (timed on a subset of the
  shifted circuits and scaled linearly: stated in the output) vs ours (all 690 shifted circuits
  in one exact Aer call) vs torch autograd on the batched engine;
* noisy step on the default 10-qubit device: naive loop vs our batched path;
* PennyLane ``default.qubit`` (broadcast probabilities, backprop gradient) when the bench
  virtualenv ``.venv-bench`` has it (run in a subprocess: it needs numpy 2).

Run: ``.venv/bin/python -m bench.quantum_bench`` (about a minute).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import torch

from bench.common import median_time, save_result
from qnm_hw.env.layout import OBS_DIM, OBS_LAYOUT
from qnm_hw.hardware.quantum import load_backend
from qnm_hw.hybrid.planner import QAOAPlanner

N_AGENTS = 10
SHOTS = 500
ROOT = Path(__file__).resolve().parents[1]


def observations(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    obs = rng.uniform(0.0, 0.8, (N_AGENTS, OBS_DIM))
    tgt = rng.normal(size=(N_AGENTS, 3))
    obs[:, OBS_LAYOUT["target_direction"]] = tgt / np.linalg.norm(tgt, axis=1, keepdims=True)
    return obs.astype(np.float32)


def naive_circuit(angles: np.ndarray, n: int = 6, p: int = 2):
    """What a straightforward implementation does: build the bound circuit from scratch."""
    from qiskit import QuantumCircuit

    qc = QuantumCircuit(n)
    qc.h(range(n))
    k = 0
    for _ in range(p):
        for q in range(n):
            qc.rz(float(angles[k]), q)
            k += 1
        for q in range(n - 1):
            qc.rzz(float(angles[k]), q, q + 1)
            k += 1
        for q in range(n):
            qc.rx(float(angles[k]), q)
            k += 1
    qc.measure_all()
    return qc


def paired_medians(fn_a, fn_b, repeats: int = 21) -> tuple[float, float]:
    """Median times of two functions called alternately, so both see the same machine load."""
    fn_a()
    fn_b()
    ta, tb = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn_a()
        t1 = time.perf_counter()
        fn_b()
        t2 = time.perf_counter()
        ta.append(t1 - t0)
        tb.append(t2 - t1)
    return float(np.median(ta)), float(np.median(tb))


def pennylane_figures() -> dict[str, float] | None:
    py = ROOT / ".venv-bench" / "bin" / "python"
    if not py.exists():
        return None
    script = textwrap.dedent(
        """
        import json, time, statistics
        import pennylane as qml
        from pennylane import numpy as pnp
        import numpy as np
        n, p, B = 6, 2, 10
        dev = qml.device("default.qubit", wires=n)
        @qml.qnode(dev, diff_method="backprop")
        def probs(a):
            for q in range(n): qml.Hadamard(q)
            k = 0
            for _ in range(p):
                for q in range(n): qml.RZ(a[:, k], q); k += 1
                for q in range(n - 1): qml.IsingZZ(a[:, k], [q, q + 1]); k += 1
                for q in range(n): qml.RX(a[:, k], q); k += 1
            return qml.probs(wires=list(range(n))[::-1])
        rng = np.random.default_rng(0)
        a = pnp.array(rng.uniform(-2, 2, (B, 34)), requires_grad=True)
        r = rng.normal(size=(B, 64))
        def med(fn, reps=15):
            fn(); ts = []
            for _ in range(reps):
                t0 = time.perf_counter(); fn(); ts.append(time.perf_counter() - t0)
            return statistics.median(ts)
        fwd = med(lambda: probs(a))
        grad_fn = qml.grad(lambda x: pnp.sum(probs(x) * r))
        grad = med(lambda: grad_fn(a), reps=7)
        print(json.dumps({"forward_s": fwd, "gradient_s": grad, "version": qml.__version__}))
        """
    )
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": ""}
    try:
        out = subprocess.run(
            [str(py), "-c", script], capture_output=True, text=True, timeout=300, env=env
        )
        return json.loads(out.stdout.strip().splitlines()[-1])
    except (subprocess.SubprocessError, ValueError, IndexError):
        return None


def main() -> None:
    torch.set_num_threads(1)
    from qiskit import transpile
    from qiskit.transpiler import generate_preset_pass_manager
    from qiskit_aer import AerSimulator
    from qiskit_aer.noise import NoiseModel

    obs = observations()
    planner = QAOAPlanner(n_agents=N_AGENTS)
    inp = planner.prepare(obs)
    angles = planner.angles(inp)
    template = planner.template
    sv = load_backend("aer-statevector")
    noisy = load_backend("aer-noisy")
    rows: list[dict] = []

    def row(case, ours, peer, peer_name, goal=""):
        rows.append(
            {
                "case": case,
                "ours_ms": ours * 1e3,
                "peer": peer_name,
                "peer_ms": peer * 1e3,
                "ratio_peer_over_ours": peer / ours,
                "goal": goal,
            }
        )

    # -- decision step ----------------------------------------------------------------------
    sim = AerSimulator(method="statevector")

    def naive_step():
        for a in angles:
            qc = transpile(naive_circuit(a), sim)
            sim.run(qc, shots=SHOTS).result().get_counts()

    t_naive = median_time(naive_step, repeats=3)
    compiled = sv.compile(template)
    isa = compiled.isa
    binds = [{p: angles[:, i] for i, p in enumerate(isa.parameters)}]
    floor_sim = sv.simulator
    t_ours, t_floor = paired_medians(
        lambda: sv.sample_counts(template, angles, shots=SHOTS),
        lambda: floor_sim.run(isa, parameter_binds=binds, shots=SHOTS).result(),
        repeats=31,
    )
    t_ours_step = median_time(lambda: planner.sample(obs, sv, SHOTS), repeats=15)
    from qnm_hw.core.registry import load_profile
    from qnm_hw.hardware.quantum.aer import AerBackend

    sv_aer = AerBackend(
        load_profile("aer-statevector"), sv.options.model_copy(update={"sampling": "aer"})
    )
    t_ours_aer, t_floor2 = paired_medians(
        lambda: sv_aer.sample_counts(template, angles, shots=SHOTS),
        lambda: floor_sim.run(isa, parameter_binds=binds, shots=SHOTS).result(),
        repeats=31,
    )
    engine = planner.engine
    a_t = torch.from_numpy(angles)
    t_torch, t_numpy = paired_medians(
        lambda: engine.probabilities_torch(a_t), lambda: engine.probabilities(angles), 301
    )
    t_dist = median_time(lambda: planner.distribution(obs), repeats=100)
    t_dist_prep = median_time(lambda: planner.distribution(inp), repeats=100)
    row("decision: Aer batched vs naive loop", t_ours, t_naive, "naive", ">= 100x")
    row("decision: Aer batched vs Aer floor", t_ours, t_floor, "aer-floor", "ours <= 1.3x floor")
    row(
        "decision: ours with sampling='aer' vs Aer floor",
        t_ours_aer,
        t_floor2,
        "aer-floor",
        "ours <= 1.3x floor",
    )
    row(
        "decision: planner.sample (costs+mask+draw) vs Aer floor",
        t_ours_step,
        t_floor,
        "aer-floor",
        "",
    )
    row(
        "decision: torch engine vs numpy statevector limit",
        t_torch,
        t_numpy,
        "numpy-limit",
        "ours <= 2x limit",
    )
    row(
        "decision: planner.distribution, prepared inputs, vs numpy limit",
        t_dist_prep,
        t_numpy,
        "numpy-limit",
        "ours <= 2x limit",
    )
    row(
        "decision: planner.distribution incl. plan scoring vs numpy limit",
        t_dist,
        t_numpy,
        "numpy-limit",
        "",
    )

    # -- gradient ---------------------------------------------------------------------------
    rows_ps = planner.shifted_angles(angles)  # [10 * 69, 34]
    subset = 23
    sim_exact = AerSimulator(method="statevector")

    def naive_grad_subset():
        for a in rows_ps[:subset]:
            qc = naive_circuit(a)
            qc.remove_final_measurements()
            qc.save_probabilities()
            qc = transpile(qc, sim_exact)
            sim_exact.run(qc, shots=1).result().data()["probabilities"]

    t_naive_sub = median_time(naive_grad_subset, repeats=2, warmup=1)
    t_naive_grad = t_naive_sub * len(rows_ps) / subset
    t_ps = median_time(
        lambda: planner.gradient(obs, method="parameter-shift", backend=sv), repeats=5
    )
    t_auto = median_time(lambda: planner.gradient(obs), repeats=50)
    t_auto_prep = median_time(lambda: planner.gradient(inp), repeats=50)

    a_leaf = torch.tensor(angles, requires_grad=True)
    rew = torch.from_numpy(-inp.costs)

    def engine_grad():
        a_leaf.grad = None
        (engine.probabilities_torch(a_leaf) * rew).sum().backward()

    t_engine_grad = median_time(engine_grad, repeats=100)
    row(
        "gradient: Aer batched parameter-shift vs naive loop",
        t_ps,
        t_naive_grad,
        f"naive (timed {subset} of {len(rows_ps)} circuits, scaled)",
        ">= 100x",
    )
    row(
        "gradient: planner autograd (full objective) vs Aer parameter-shift",
        t_auto,
        t_ps,
        "aer-parameter-shift",
        "",
    )
    row(
        "gradient: planner autograd, prepared inputs, vs engine fwd+bwd limit",
        t_auto_prep,
        t_engine_grad,
        "engine-autograd-limit",
        "ours <= 2x limit",
    )
    row(
        "gradient: planner autograd incl. plan scoring vs engine fwd+bwd limit",
        t_auto,
        t_engine_grad,
        "engine-autograd-limit",
        "",
    )

    # -- noisy step -------------------------------------------------------------------------
    device = noisy.device
    naive_noise = NoiseModel.from_backend(device.backend)
    naive_sim = AerSimulator(method="density_matrix", noise_model=naive_noise)

    def naive_noisy():
        for a in angles:
            pm = generate_preset_pass_manager(3, target=device.target)
            qc = pm.run(naive_circuit(a))
            naive_sim.run(qc, shots=SHOTS).result().get_counts()

    t_naive_noisy = median_time(naive_noisy, repeats=2)
    t_noisy = median_time(lambda: noisy.sample_counts(template, angles, shots=SHOTS), repeats=7)
    row(
        "noisy decision (10-qubit device): batched vs naive loop",
        t_noisy,
        t_naive_noisy,
        "naive",
        ">= 6x",
    )

    pl = pennylane_figures()
    if pl is not None:
        row(
            "decision: torch engine vs PennyLane default.qubit broadcast",
            t_torch,
            pl["forward_s"],
            f"pennylane {pl['version']}",
            "",
        )
        row(
            "gradient: planner autograd vs PennyLane backprop",
            t_auto,
            pl["gradient_s"],
            f"pennylane {pl['version']}",
            "",
        )

    print(f"quantum bench: {N_AGENTS} agents, 6 qubits, p=2, {SHOTS} shots, torch threads 1")
    print(f"naive gradient: timed {subset} of {len(rows_ps)} shifted circuits, scaled linearly")
    if pl is None:
        print("PennyLane: not measured (no .venv-bench with pennylane)")
    w = max(len(r["case"]) for r in rows)
    print(f"{'case':<{w}}  {'ours ms':>10}  {'peer ms':>10}  {'peer/ours':>9}  goal")
    for r in rows:
        print(
            f"{r['case']:<{w}}  {r['ours_ms']:>10.3f}  {r['peer_ms']:>10.3f}  "
            f"{r['ratio_peer_over_ours']:>9.2f}  {r['goal']}"
        )
    save_result(
        "quantum",
        rows,
        n_agents=N_AGENTS,
        shots=SHOTS,
        naive_gradient_note=f"timed {subset} of {len(rows_ps)} circuits and scaled linearly",
        pennylane=pl,
        python=sys.version.split()[0],
        measured_at=time.strftime("%Y-%m-%dT%H:%M:%S"),
    )


if __name__ == "__main__":
    main()
