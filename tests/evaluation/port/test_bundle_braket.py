"""The bundle's quantum half needs no qnm-hw code: manifest data + planner.qasm in Braket.

``plan_distribution_from_bundle`` reads only the bundle's files (``manifest.json``'s
``angle_map`` section, ``planner.json``, ``planner.qasm``) and uses only numpy and Amazon
Braket's local simulator; qnm-hw is imported solely to compute the reference it must match.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

braket = pytest.importorskip("braket.default_simulator")
from braket.ir.openqasm import Program  # noqa: E402


def _angles_from_manifest(spec: dict, theta: np.ndarray, obs: np.ndarray) -> np.ndarray:
    """Observation -> gate angles, transcribed from the manifest's formulas and numbers."""
    f = {k: obs[a:b] for k, (a, b) in spec["observation"]["fields"].items()}
    plans = spec["plans"]
    dx, dy = np.array(plans["dx"]), np.array(plans["dy"])
    caution, alt_t = np.array(plans["caution"]), np.array(plans["altitude_target"])
    d = dict(zip(plans["directions"], range(len(plans["directions"])), strict=True))
    nofly = f["nofly_proximity"]
    danger = np.maximum(
        np.maximum(f["obstacle_proximity"], f["agent_proximity"]),
        np.where(nofly > 0, np.minimum(1.0, nofly + 0.25), 0.0),
    )
    zero = np.zeros_like(dx)
    horizontal = np.maximum.reduce(
        [
            np.where(dx > 0, danger[d["x+"]], zero),
            np.where(dx < 0, danger[d["x-"]], zero),
            np.where(dy > 0, danger[d["y+"]], zero),
            np.where(dy < 0, danger[d["y-"]], zero),
        ]
    )
    band, height = spec["risk"]["dead_band"], f["position"][2]
    dz = alt_t - height
    vertical = np.where(dz > band, danger[d["z+"]], np.where(dz < -band, danger[d["z-"]], zero))
    risk = np.maximum(horizontal, vertical)
    feasible = risk < spec["feasible"]["threshold"]
    if not feasible.any():
        feasible = risk <= risk.min() + 1e-12
    w = spec["cost"]["weights"]
    speed = np.linalg.norm(f["velocity"]) / np.sqrt(3.0)
    tgt, cov = f["target_direction"], f["coverage_local"]
    u_target = dx * tgt[0] + dy * tgt[1]
    u_cov = (
        np.maximum(dx, 0) * cov[0]
        + np.maximum(-dx, 0) * cov[1]
        + np.maximum(dy, 0) * cov[2]
        + np.maximum(-dy, 0) * cov[3]
    ) / (np.abs(dx) + np.abs(dy))
    targets = plans["altitude_targets"]
    preferred = np.clip(height + 0.5 * tgt[2], min(targets), max(targets))
    near = float(risk.max() >= 0.4)
    cost = (
        w["safety"] * risk * (1 - 0.5 * caution)
        + w["speed_w"] * speed * (1 - caution)
        - (w["target"] * u_target + w["coverage"] * u_cov) * (1 - 0.4 * caution)
        + w["altitude"] * np.abs(alt_t - preferred)
        + w["prior"] * (caution != near)
        + w["infeasible_penalty"] * (~feasible)
    )
    std = cost.std()
    cn = (cost - cost.mean()) / (std if std > 1e-9 else 1.0)
    feats = (np.array(spec["features"]["walsh_matrix"]) @ cn)[: spec["features"]["num_features"]]
    fx = np.append(feats, 1.0)  # feature index -1 means 1
    return np.array(
        [sum(s * fx[fi] * theta[p] for p, fi, s in terms) for terms in spec["angles"]["jacobian"]]
    ), feasible


def plan_distribution_from_bundle(bundle: Path, agent: int, obs: np.ndarray) -> np.ndarray:
    """pi(z | obs) for one agent from the bundle's files, Braket and numpy only."""
    from braket.default_simulator import StateVectorSimulator

    manifest = json.loads((bundle / "manifest.json").read_text())
    spec = manifest["angle_map"]
    theta = np.array(json.loads((bundle / "planner.json").read_text())["params"][agent])
    angles, feasible = _angles_from_manifest(spec, theta, obs)
    qasm = (bundle / "planner.qasm").read_text()  # verbatim
    inputs = dict(zip(spec["angles"]["qasm_inputs"], map(float, angles), strict=True))
    sim = StateVectorSimulator()
    context = sim.parse_program(Program(source=qasm, inputs=inputs))
    n = context.circuit.num_qubits
    simulation = sim.initialize_simulation(qubit_count=n, shots=0, batch_size=1)
    simulation.evolve(context.circuit.instructions)
    # Braket orders outcomes with qubit 0 as the most significant bit; plans use bit q = qubit q.
    p_braket = np.asarray(simulation.probabilities).reshape((2,) * n)
    p = p_braket.transpose(tuple(reversed(range(n)))).reshape(-1)
    rule = spec["distribution"]
    m = np.where(feasible, p, 0.0) if rule["masked"] else p
    if m.sum() <= rule["fallback_below"]:
        return feasible / feasible.sum()
    return m / m.sum()


def test_braket_reproduces_the_plan_distribution_from_the_bundle_alone(exported, trained_run):
    from qnm_hw.agent.planner import make_planner
    from qnm_hw.evaluation.bundle import load_bundle
    from qnm_hw.runs.driver import load_run_config, make_env

    bundle = load_bundle(exported)
    assert "include" not in bundle.qasm  # self-contained: no stdgates.inc
    state = bundle.planner_state
    planner = make_planner(
        state["config"]["kind"],
        **{k: v for k, v in state["config"].items() if k in ("n_agents", "depth", "mask")},
    )
    planner.load_state_dict(state)
    env = make_env(load_run_config(trained_run))
    obs, _ = env.reset(seed=11)
    agents = list(obs)
    observations = np.stack([obs[a] for a in agents]).astype(np.float64)
    exact = planner.distribution(observations)
    tvds = []
    for i in range(len(agents)):
        pi = plan_distribution_from_bundle(exported, i, observations[i])
        tvds.append(0.5 * np.abs(pi - exact[i]).sum())
    assert max(tvds) <= 1e-9, tvds
