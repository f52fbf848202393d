"""The energy model's per-decision figures at the paper's settings (modelled, not measured).

One paper-preset episode of the hybrid (10 agents, 50 steps, its configured backends, the
network and planner as initialised from seed 0, greedy): at every step the hybrid's own network
decision is re-run on its runner with the inputs the hybrid built (observation + plan features),
and :mod:`qnm_hw.hardware.neuromorphic.energy` gives, per decision and agent:

* at **45 nm** (one node, Horowitz 2014): the SNN event-driven, the same-size dense network
  (same inputs, 128 hidden, one output per action, same guard), the planner's classical cost,
  and the hybrid decision = SNN + planner; the claim "the SNN uses more than 40% less energy" is
  checked as SNN / dense < 0.6 at this node;
* at **14 nm** (Loihi, Davies et al. 2018), separately: the SNN on Loihi. Not compared with a
  45 nm figure.

The network is untrained (seed 0's initialisation); the SNN figure depends on the hidden spike
count, so the spike-independent part of the SNN and the break-even spike count are reported too.

Run: ``.venv/bin/python -m bench.energy_bench`` (writes ``bench/results/energy.json``).
"""

from __future__ import annotations

import numpy as np

from bench.common import save_result
from qnm_hw.core.config import load_config
from qnm_hw.hardware.neuromorphic.energy import (
    ENERGY_CONSTANTS,
    energy_per_decision,
    mac_energy_j,
    operation_counts,
)
from qnm_hw.hybrid.plans import plan_features
from qnm_hw.runs.driver import env_spec, make_algorithm, make_env

CLAIM_RATIO = 0.6  # "more than 40% less energy"


def _episode(seed: int = 0) -> dict[str, list[float]]:
    """Per-step modelled figures (J, mean over agents) of one greedy paper-preset episode."""
    cfg = load_config("paper")
    env = make_env(cfg)
    algo = make_algorithm(cfg, env_spec(env))
    out: dict[str, list[float]] = {"snn": [], "dense": [], "loihi": [], "gauge": [], "hidden": []}
    try:
        env.reset(seed=seed)
        obs = env.observe_all()
        algo.begin_episode(obs, explore=False, episode=0, record=False)
        for _ in range(cfg.env.max_cycles):
            res = algo.act(obs, explore=False)
            inputs = np.concatenate([obs, plan_features(res.trace["z"])], axis=1)
            dec = algo.runner.decide(inputs.astype(np.float32))
            spec = algo.runner.spec
            out["snn"].append(float(energy_per_decision(dec, spec, "snn-45nm").mean()))
            out["dense"].append(float(energy_per_decision(dec, spec, "dense-45nm").mean()))
            out["loihi"].append(float(energy_per_decision(dec, spec, "loihi-14nm").mean()))
            out["gauge"].append(float(res.gauges.get("energy_per_decision_j", np.nan)))
            out["hidden"].append(float(dec.hidden_spikes.mean()))
            obs, _, _, terminated, truncated = env.step_array(res.actions)
            if np.all(terminated | truncated):
                break
        out["planner"] = [algo.planner_energy_j]
        q = cfg.quantum  # the counts behind planner_energy_j, recorded beside it
        out["planner_ops"] = algo.planner.classical_ops(q.shots, q.replan_every)
        out["spec"] = [
            spec.n_in,
            spec.n_hidden,
            spec.n_out,
            spec.n_actions,
            spec.n_guard,
            spec.steps,
        ]
        out["fixed"] = [_fixed_snn_j(dec, spec)]
    finally:
        algo.close()
        env.close()
    return out


def _fixed_snn_j(dec, spec) -> float:
    """The SNN's spike-independent 45 nm part: input MACs and neuron updates."""
    ops = operation_counts(dec, spec)
    k = ENERGY_CONSTANTS["45nm"]
    update = k["fmul32"] + 2 * k["fadd32"] + 2 * k["sram_read32"]
    return float(ops["input_macs"][0] * mac_energy_j() + ops["neuron_updates"][0] * update)


def main() -> None:
    ep = _episode()
    m = {k: float(np.mean(v)) for k, v in ep.items() if k not in ("spec", "planner_ops")}
    hybrid = m["snn"] + m["planner"]
    ratio = m["snn"] / m["dense"]
    verdict = "reproduced" if ratio < CLAIM_RATIO else "refuted"
    n_in, n_hidden, n_out, n_actions, n_guard, steps = ep["spec"]
    k = ENERGY_CONSTANTS["45nm"]
    per_spike = n_out * (k["fadd32"] + k["sram_read32"])  # a hidden spike's synops at 45 nm
    spare = m["dense"] - m["fixed"]
    break_even = spare / per_spike if spare > 0 else None  # hidden spikes per decision
    rows = [
        {
            "case": "SNN vs same-size dense, 45 nm (modelled)",
            "ours": m["snn"],
            "peer": m["dense"],
            "ratio": ratio,
            "unit": "J per decision and agent",
        },
        {
            "case": "hybrid (SNN + planner classical) vs same-size dense, 45 nm (modelled)",
            "ours": hybrid,
            "peer": m["dense"],
            "ratio": hybrid / m["dense"],
            "unit": "J per decision and agent",
        },
    ]
    for r in rows:
        print(f"{r['case']}: {r['ours']:.3e} J vs {r['peer']:.3e} J, ratio {r['ratio']:.2f}")
    print(f"planner classical (45 nm, modelled): {m['planner']:.3e} J")
    print(f"SNN on Loihi (14 nm, modelled, not compared): {m['loihi']:.3e} J")
    print(
        f"SNN spike-independent part {m['fixed']:.3e} J vs dense {m['dense']:.3e} J; "
        f"break-even hidden spikes per decision: {break_even}"
    )
    print(f"claim 'SNN > 40% less energy' (SNN/dense < {CLAIM_RATIO}): {verdict} (modelled)")
    save_result(
        "energy",
        rows,
        label="modelled (operation counts x per-operation energies; not a measurement)",
        network={
            "n_in": n_in,
            "n_hidden": n_hidden,
            "n_out": n_out,
            "n_actions (the dense network's outputs)": n_actions,
            "n_guard": n_guard,
            "steps": steps,
            "mean_hidden_spikes": m["hidden"],
            "weights": "untrained (paper preset, seed 0)",
            "break_even_hidden_spikes": break_even,
        },
        modelled_j_45nm={
            "snn": m["snn"],
            "dense_same_size": m["dense"],
            "planner_classical": m["planner"],
            "planner_classical_ops": ep["planner_ops"],
            "hybrid": hybrid,
            "snn_spike_independent": m["fixed"],
            "hybrid_gauge": m["gauge"],
        },
        modelled_j_14nm_loihi={"snn": m["loihi"]},
        sources={k: v["source"] for k, v in ENERGY_CONSTANTS.items()},
        claim={
            "text": "the SNN uses more than 40% less energy",
            "test": "SNN/dense < 0.6 at 45 nm",
            "ratio": ratio,
            "verdict": verdict,
        },
        command=".venv/bin/python -m bench.energy_bench",
    )


if __name__ == "__main__":
    main()
