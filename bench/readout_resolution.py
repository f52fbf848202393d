"""Does the spiking Q-network's decision have resolution? Ties and margins before and after.

Measures, on held-out observations of a preset's forest (episodes on the evaluation seeds,
disjoint from the demonstration episodes), the decision of the paper's network (3-layer LIF,
128 hidden, threshold 1, refractory 2 ms, tau_syn 10 ms, 20 steps) read out two ways:

* ``population = 1``: one output neuron per action (the readout of main before issue 12);
* ``population = 8``: eight output neurons per action, Q = the group's spike count;
* ``dueling``: eight per action plus a value group of eight; the action groups carry only the
  advantages at a fixed 0.1 Q per spike (:mod:`qnm_hw.hardware.neuromorphic.spec`).

For each readout: the tie rate (top two action counts equal: the argmax is decided by index
order), the distribution of the top-1/top-2 spike margin, and agreement with the rule-based
prior, at initialisation and after the DQfD warm start on the prior's demonstrations
(:meth:`~qnm_hw.spiking.learner.SpikingDQN.pretrain`). The decisions are computed on the
torch twin, which reproduces Nengo's spike counts exactly.

Usage: ``python -m bench.readout_resolution [--preset demo] [--updates 300] [--episodes 3]``;
writes ``bench/results/hybrid/readout_resolution.{json,md}``.
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np
import torch

from bench.common import RESULTS, machine
from qnm_hw.core.atomic import write_bytes_atomic, write_json_atomic
from qnm_hw.core.config import load_config
from qnm_hw.hybrid.plans import plan_costs, plan_features, plan_prior
from qnm_hw.runs.driver import episode_seed, make_env
from qnm_hw.safety.prior import prior_actions
from qnm_hw.spiking.learner import DQNConfig, SpikingDQN

OUT = RESULTS / "hybrid"


def prior_rollouts(config: Any, episodes: int, evaluation: bool) -> dict[str, np.ndarray]:
    """Transitions of the prior acting, with the classical plan's features as network input."""
    env = make_env(config)
    rows: dict[str, list[np.ndarray]] = {k: [] for k in ("x", "a", "r", "x2", "d")}
    for k in range(episodes):
        env.reset(seed=episode_seed(config.seed, k, evaluation=evaluation))
        obs = env.observe_all()
        alive = np.ones(len(obs), dtype=bool)
        while alive.any():
            z = plan_prior(*plan_costs(obs)).argmax(axis=1)
            x = np.concatenate([obs, plan_features(z)], axis=1)
            a = prior_actions(obs)
            nxt, rew, _, term, trunc = env.step_array(a)
            x2 = np.concatenate([nxt, plan_features(z)], axis=1)
            for key, v in zip(rows, (x, a, rew, x2, term), strict=True):
                rows[key].append(np.asarray(v)[alive])
            obs, alive = nxt, ~(term | trunc)
    env.close()
    return {k: np.concatenate(v) for k, v in rows.items()}


def resolution(dqn: SpikingDQN, x: np.ndarray, labels: np.ndarray) -> dict[str, float]:
    """Tie rate, spike-margin quantiles and agreement with ``labels`` of the greedy decision."""
    with torch.no_grad():
        _, r = dqn.q(torch.from_numpy(x.astype(np.float32)), surrogate=False)
        counts = dqn.q.action_counts(r.out_counts).numpy()
    top = np.sort(counts, axis=1)
    margin = top[:, -1] - top[:, -2]
    q = np.quantile(margin, [0.1, 0.25, 0.5, 0.75, 0.9])
    return {
        "tie_rate": float(np.mean(margin == 0)),
        "silent_rate": float(np.mean(top[:, -1] == 0)),
        "margin_p10": float(q[0]),
        "margin_p25": float(q[1]),
        "margin_median": float(q[2]),
        "margin_p75": float(q[3]),
        "margin_p90": float(q[4]),
        "max_action_count": float(top[:, -1].max()),
        "agree_with_prior": float(np.mean(counts.argmax(axis=1) == labels)),
    }


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """Measure and write the result files; returns the result."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="demo")
    ap.add_argument("--episodes", type=int, default=3, help="demonstration episodes")
    ap.add_argument("--updates", type=int, default=300, help="warm-start updates")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    config = load_config(args.preset, overrides={"seed": args.seed})
    demo = prior_rollouts(config, args.episodes, evaluation=False)
    held = prior_rollouts(config, 2, evaluation=True)
    nc = config.neuro
    rows = []
    for readout, pop, dueling in (
        ("single", 1, False),
        ("population", 8, False),
        ("dueling", 8, True),
    ):
        dqn = SpikingDQN(
            DQNConfig(
                n_in=demo["x"].shape[1],
                n_hidden=nc.n_hidden,
                steps=nc.steps_per_decision,
                population=pop,
                dueling=dueling,
                advantage_scale=nc.advantage_scale,
                seed=args.seed,
                demo_margin=nc.demo_margin,
            )
        )
        before = resolution(dqn, held["x"], held["a"])
        dqn.observe_demo(demo["x"], demo["a"], demo["r"], demo["x2"], demo["d"])
        dqn.pretrain(args.updates)
        after = resolution(dqn, held["x"], held["a"])
        rows += [
            {"readout": readout, "population": pop, "phase": "init", **before},
            {
                "readout": readout,
                "population": pop,
                "phase": f"warm start ({args.updates} updates)",
                **after,
            },
        ]
    result = {
        "preset": args.preset,
        "seed": args.seed,
        "updates": args.updates,
        "episodes": args.episodes,
        "demo_transitions": len(demo["a"]),
        "held_out_decisions": len(held["a"]),
        "rows": rows,
        "machine": machine(),
    }
    OUT.mkdir(parents=True, exist_ok=True)
    write_json_atomic(OUT / "readout_resolution.json", result)
    write_bytes_atomic(OUT / "readout_resolution.md", _markdown(result).encode())
    return result


def _markdown(res: dict[str, Any]) -> str:
    cols = ("tie_rate", "silent_rate", "margin_p10", "margin_median", "margin_p90")
    lines = [
        f"# Readout resolution ({res['preset']} preset, seed {res['seed']})",
        "",
        f"{res['held_out_decisions']} held-out decisions (evaluation seeds); warm start on "
        f"{res['demo_transitions']} demonstrations of the prior. Margin = top-1 minus top-2 "
        "action spike count. Command: `python -m bench.readout_resolution --preset "
        f"{res['preset']} --updates {res['updates']} --episodes {res['episodes']}`.",
        "",
        "| readout | population | phase | " + " | ".join(cols) + " | agree with prior |",
        "|---" * (len(cols) + 4) + "|",
    ]
    for r in res["rows"]:
        cells = " | ".join(f"{r[c]:.3g}" for c in cols)
        lines.append(
            f"| {r['readout']} | {r['population']} | {r['phase']} | {cells} | "
            f"{r['agree_with_prior']:.3f} |"
        )
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(_markdown(main()))
