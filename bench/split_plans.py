"""What the observation split and the exact classical optimiser change in the planner's plans.

On observations of the rule-based prior acting in a preset's forest (training-phase episode
seeds of master seed 0, never a protocol seed), per decision and agent:

* ``classical_vs_prior``: how often the exact classical optimiser of the cost the circuit
  encodes (``[quantum] plans = "classical"``, :meth:`~qnm_hw.hybrid.planner.QuantumPlanner.
  optimal_plans`) picks another plan than the argmax of the rule-based plan prior (what
  ``classical`` was before issue 33, now ``plans = "prior"``), with the full and the split
  observation;
* ``classical_cost_gap_full``: the full plan cost of that optimiser's plan minus the lowest
  feasible full cost (the prior's argmax): what optimising the circuit's truncated cost
  (its Z and nearest-neighbour ZZ Walsh terms) instead of the whole cost gives up;
* ``split_vs_full``: how often the split planner's optimal plan differs from the full one's;
* ``split_plan_cost_gap``: the full-observation cost of the split planner's plan minus that of
  the full planner's, both on the full cost (what the planner's blindness to the reactive
  fields costs in the full cost's own units; >= 0 up to the Walsh truncation);
* the share of plans the mask removes (the same in both modes: feasibility reads the whole
  observation).

Usage: ``python -m bench.split_plans [--preset paper] [--episodes 3]``; writes
``bench/results/hybrid/split_plans.{json,md}``.
"""

from __future__ import annotations

import argparse

import numpy as np

from bench.common import RESULTS, machine, measured
from qnm_hw.core.atomic import write_bytes_atomic, write_json_atomic
from qnm_hw.core.config import load_config
from qnm_hw.hybrid.planner import make_planner
from qnm_hw.hybrid.plans import plan_prior
from qnm_hw.runs.driver import episode_seed, make_env
from qnm_hw.safety.prior import prior_actions

OUT = RESULTS / "hybrid"


def prior_observations(preset: str, episodes: int) -> np.ndarray:
    """``[steps, n_agents, OBS_DIM]``: the prior acting, training-phase seeds of master seed 0."""
    config = load_config(preset)
    env = make_env(config)
    rows = []
    for k in range(episodes):
        env.reset(seed=episode_seed(0, k, evaluation=False))
        obs = env.observe_all()
        for _ in range(config.env.max_cycles):
            rows.append(obs)
            obs, _, _, term, trunc = env.step_array(prior_actions(obs))
            if (term | trunc).all():
                break
    env.close()
    return np.stack(rows)


def measure(steps: np.ndarray) -> dict[str, float]:
    """The shares and the cost gap of the module docstring over every (step, agent)."""
    n = steps.shape[1]
    full = make_planner("qaoa", n_agents=n)
    split = make_planner("qaoa", n_agents=n, observation="split")
    keys = ("cf", "cs", "cgap", "sf", "gap", "masked")
    out: dict[str, list[np.ndarray]] = {k: [] for k in keys}
    rows = np.arange(n)
    for obs in steps:
        fi, si = full.prepare(obs), split.prepare(obs)
        zf, zs = full.optimal_plans(fi), split.optimal_plans(si)
        zp = plan_prior(fi.costs, fi.feasible).argmax(axis=1)
        out["cf"].append(zf != zp)
        out["cs"].append(zs != plan_prior(si.costs, si.feasible).argmax(axis=1))
        out["cgap"].append(fi.costs[rows, zf] - fi.costs[rows, zp])
        out["sf"].append(zs != zf)
        out["gap"].append(fi.costs[rows, zs] - fi.costs[rows, zf])
        out["masked"].append(1.0 - fi.feasible.mean(axis=1))
    mean = {k: float(np.mean(np.concatenate(v))) for k, v in out.items()}
    return {
        "decisions": int(steps.shape[0] * n),
        "classical_vs_prior_full": mean["cf"],
        "classical_vs_prior_split": mean["cs"],
        "classical_cost_gap_full": mean["cgap"],
        "split_vs_full": mean["sf"],
        "split_plan_cost_gap": mean["gap"],
        "masked_share": mean["masked"],
    }


def main(argv: list[str] | None = None) -> None:
    """Measure and write the JSON and Markdown results."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="paper")
    ap.add_argument("--episodes", type=int, default=3)
    args = ap.parse_args(argv)
    res = measure(prior_observations(args.preset, args.episodes))
    cmd = f"python -m bench.split_plans --preset {args.preset} --episodes {args.episodes}"
    record = {"command": cmd, "preset": args.preset, "episodes": args.episodes, **res}
    record["machine"], record["measured"] = machine(), measured()
    write_json_atomic(OUT / "split_plans.json", record)
    lines = [
        "# The planner's plans under the observation split",
        "",
        f"`{cmd}` ({res['decisions']} decisions of the prior acting).",
        "",
        "| measure | value |",
        "|---|---|",
        *(f"| {k} | {v:.4g} |" for k, v in res.items() if k != "decisions"),
        "",
    ]
    write_bytes_atomic(OUT / "split_plans.md", "\n".join(lines).encode())
    print("\n".join(lines))


if __name__ == "__main__":
    main()
