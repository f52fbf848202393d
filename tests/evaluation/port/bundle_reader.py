"""Reading a bundle's quantum half with no qnm-hw code: angles from the manifest's data.

Shared by the tests that run the bundle's circuit files in other SDKs (Braket, Cirq, pytket).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np


def angles_from_manifest(spec: dict, theta: np.ndarray, obs: np.ndarray) -> np.ndarray:
    """Observation -> gate angles and the mask, transcribed from the manifest's data.

    ``cost_observation`` (the observation split): the cost sees only its fields, the others
    set to 0; the mask is the whole observation's feasibility.
    """
    f = {k: obs[a:b] for k, (a, b) in spec["observation"]["fields"].items()}
    seen = spec.get("cost_observation", {"fields": list(f)})["fields"]
    view = {k: (v if k in seen else np.zeros_like(v)) for k, v in f.items()}
    cost, _ = _cost(spec, view)
    _, feasible = _cost(spec, f)
    std = cost.std()
    cn = (cost - cost.mean()) / (std if std > 1e-9 else 1.0)
    feats = (np.array(spec["features"]["walsh_matrix"]) @ cn)[: spec["features"]["num_features"]]
    fx = np.append(feats, 1.0)  # feature index -1 means 1
    return np.array(
        [sum(s * fx[fi] * theta[p] for p, fi, s in terms) for terms in spec["angles"]["jacobian"]]
    ), feasible


def _cost(spec: dict, f: dict) -> tuple[np.ndarray, np.ndarray]:
    """The manifest's ``risk``, ``feasible`` and ``cost`` formulas on the fields ``f``."""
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
    return cost, feasible


def bundle_angles(bundle: Path, agent: int, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray, dict]:
    """One agent's gate angles for ``obs``, its feasible plans, and the manifest's angle map."""
    spec = json.loads((bundle / "manifest.json").read_text())["angle_map"]
    theta = np.array(json.loads((bundle / "planner.json").read_text())["params"][agent])
    angles, feasible = angles_from_manifest(spec, theta, obs)
    return angles, feasible, spec


def plan_distribution(p: np.ndarray, feasible: np.ndarray, spec: dict) -> np.ndarray:
    """pi(z) from outcome probabilities ``p`` (Qiskit order), by the manifest's stated rule."""
    rule = spec["distribution"]
    m = np.where(feasible, p, 0.0) if rule["masked"] else p
    if m.sum() <= rule["fallback_below"]:
        return feasible / feasible.sum()
    return m / m.sum()


def qiskit_order(p_big_endian: np.ndarray, n: int) -> np.ndarray:
    """Probabilities with qubit 0 most significant -> Qiskit's order (qubit 0 least)."""
    return np.asarray(p_big_endian).reshape((2,) * n).transpose(tuple(reversed(range(n)))).ravel()


def qnm_hw_reference(bundle_path: Path, run_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    """Observations of a fresh episode (seed 11) and qnm-hw's exact pi(z | o) for them.

    The one place the readers' tests import qnm-hw: the reference they must match.
    """
    from qnm_hw.evaluation.bundle import load_bundle
    from qnm_hw.hybrid.planner import make_planner
    from qnm_hw.runs.driver import load_run_config, make_env

    state = load_bundle(bundle_path).planner_state
    keys = ("n_agents", "depth", "mask", "observation")
    settings = {k: v for k, v in state["config"].items() if k in keys}
    planner = make_planner(state["config"]["kind"], **settings)
    planner.load_state_dict(state)
    env = make_env(load_run_config(run_dir))
    obs, _ = env.reset(seed=11)
    observations = np.stack([obs[a] for a in obs]).astype(np.float64)
    return observations, planner.distribution(observations)
