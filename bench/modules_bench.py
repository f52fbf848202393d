"""Where a paper-preset step goes: CPU time per module of the hybrid on its paper stack.

Builds the paper preset's hybrid (10 agents, 40x40x10 forest, aer-noisy with its mitigation,
nengo-cpu), plays ``--warmup`` exploring steps so the replay holds batches, then times each part
of a training step on the same observations ``--repeats`` times and reports the median CPU
time of one call (process CPU time, all threads: the Aer and backend-caller threads count) and
its share of a step (calls per step: the quantum plan runs every ``replan_every`` = 5 steps,
the planner's gradient step and the checkpoint once per 50-step episode). Then times, in wall
clock, the plans on a second thread beside the DQN update and beside a pure-Python loop: whether
the circuits can run beside the learner on the second core (qiskit-aer's ``run`` keeps the GIL).

Usage: ``.venv/bin/python -m bench.modules_bench [--repeats 20] [--warmup 60]``; prints the
markdown table of the README's "Where the time goes" section and writes
``bench/results/modules.json``.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from bench.common import RESULTS, interleaved_ms, machine, measured, median_time
from qnm_hw.algorithms.base import Transition
from qnm_hw.core.atomic import write_json_atomic
from qnm_hw.core.config import load_config
from qnm_hw.hybrid.plans import plan_costs, plan_features, plan_prior
from qnm_hw.runs.directory import RunDirectory
from qnm_hw.runs.driver import env_spec, make_algorithm, make_env
from qnm_hw.safety import prior as prior_policy


def _python_loop() -> int:
    """Pure-Python work (bytecode, so the interpreter can hand the GIL over between steps)."""
    total = 0
    for i in range(1_000_000):
        total += i
    return total


def paired_wall(
    name: str, first: Callable[[], Any], second: Callable[[], Any], repeats: int
) -> dict[str, Any]:
    """Median wall ms of ``first`` and ``second`` alone and of ``first`` on a second thread
    beside ``second`` (the overlap lever: the next plans begun on the backend thread while the
    update runs), the three timed in turn in every round so that drift hits them alike.
    ``hidden`` is the share of the shorter one that the pair hides: 1 when they run side by
    side on two cores, 0 when they take their sum (one holds the GIL), below 0 when they take
    longer than their sum."""

    def together() -> None:
        worker = threading.Thread(target=first)
        worker.start()
        second()
        worker.join()

    got = interleaved_ms({"a": first, "b": second, "both": together}, repeats, warmup=0)
    a, b, both = (got[k]["wall"] for k in ("a", "b", "both"))
    hidden = (a + b - both) / min(a, b)
    return {"pair": name, "first_ms": a, "second_ms": b, "together_ms": both, "hidden": hidden}


class _EnvSteps:
    """Steps of an environment, resetting when an episode ends (resets are part of the cost)."""

    def __init__(self, env: Any) -> None:
        self.env, self.done = env, True

    def __call__(self) -> None:
        if self.done:
            self.env.reset(seed=3)
        out = self.env.step_array(np.zeros(len(self.env.possible_agents), np.int64))
        self.done = bool((out[3] | out[4]).all())


def warm_up(env: Any, algo: Any, steps: int) -> np.ndarray:
    """Play ``steps`` exploring training steps of ``algo`` (so its replay holds batches);
    returns the last observations."""
    env.reset(seed=1)
    obs = env.observe_all()
    algo.begin_episode(obs, explore=True, episode=0)
    for _ in range(steps):
        state = env.state()
        res = algo.act(obs, explore=True)
        nxt, rew, cost, term, trunc = env.step_array(res.actions)
        alive = np.ones(len(obs), dtype=bool)
        tr = Transition(obs, state, res.actions, rew, cost, nxt, env.state(), term, trunc, alive)
        algo.observe(tr)
        obs = nxt
        if (term | trunc).all():
            algo.end_episode({})
            env.reset(seed=2)
            obs = env.observe_all()
            algo.begin_episode(obs, explore=True, episode=1)
    return obs


def measure(repeats: int, warmup: int) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Median CPU ms per call of each part, with calls per step (one thread per library,
    as in a run: :func:`make_algorithm` sets it), and the wall-clock pairs of
    :func:`paired_wall`."""
    with tempfile.TemporaryDirectory(prefix="qnm-modules-") as tmp:
        cfg = load_config("paper", overrides={"out": str(Path(tmp) / "run")})
        t0 = time.process_time()
        env = make_env(cfg)
        algo = make_algorithm(cfg, env_spec(env))
        startup = (time.process_time() - t0) * 1e3
        obs = warm_up(env, algo, warmup)
        inp = algo.planner.prepare(obs)
        x = np.concatenate([obs, plan_features(algo.policy.z)], axis=1).astype(np.float32)
        every, cycles = cfg.quantum.replan_every, cfg.env.max_cycles
        rd = RunDirectory(Path(tmp) / "ckpt")

        def plans() -> Any:
            return algo.planner.sample(inp, algo.qbackend, 500, mitigation=algo.mitigation)

        parts: list[tuple[str, Callable[[], Any], float]] = [
            ("env: step (10 agents)", _EnvSteps(env), 1.0),
            ("planner: plan scoring + prior", lambda: plan_prior(*plan_costs(obs)), 1.0),
            ("planner: inputs (prepare)", lambda: algo.planner.prepare(obs), 1.0),
            ("quantum: aer-noisy plans + readout mitigation", plans, 1.0 / every),
            ("quantum: exact KL gauge (statevector)", lambda: algo.planner.distribution(inp), 1.0),
            ("neuro: nengo-cpu decision", lambda: algo.runner.decide(x), 1.0),
            ("prior actions", lambda: prior_policy.prior_actions(obs), 1.0),
            ("learner: spiking-DQN update", algo.dqn.update, 1.0),
            (
                "learner: weight sync to the runner",
                lambda: algo.runner.update_weights(algo.policy.exec_spec()),
                1.0,
            ),
            (
                "planner: gradient step (per segment)",
                lambda: algo.planner.step(obs, -plan_costs(obs)[0], method="parameter-shift"),
                1.0 / every,
            ),
            (
                "checkpoint (per episode)",
                lambda: rd.save_checkpoint("ep-000001", algo.checkpoint()),
                1.0 / cycles,
            ),
        ]
        rows = [
            {
                "part": "start-up (env + hybrid + backends)",
                "ms_per_call": startup,
                "calls_per_step": 0.0,
                "ms_per_step": 0.0,
            }
        ]
        for name, fn, per_step in parts:
            # the warm-up call: first-call costs are start-up, not steady state
            ms = 1e3 * median_time(fn, repeats, warmup=1, clock=time.process_time)
            rows.append(
                {
                    "part": name,
                    "ms_per_call": ms,
                    "calls_per_step": per_step,
                    "ms_per_step": ms * per_step,
                }
            )
        pairs = [
            paired_wall(
                "aer-noisy plans beside the spiking-DQN update", plans, algo.dqn.update, repeats
            ),
            paired_wall("aer-noisy plans beside a pure-Python loop", plans, _python_loop, repeats),
        ]
        algo.close()
        env.close()
    return rows, pairs


def table(rows: list[dict[str, Any]]) -> str:
    """The markdown table of the rows (share of the summed per-step time)."""
    total = sum(r["ms_per_step"] for r in rows)
    lines = [
        "| part | CPU ms per call | calls per step | CPU ms per step | share |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        share = f"{100 * r['ms_per_step'] / total:.0f}%" if r["calls_per_step"] else "once"
        lines.append(
            f"| {r['part']} | {r['ms_per_call']:.2f} | {r['calls_per_step']:.3g} | "
            f"{r['ms_per_step']:.2f} | {share} |"
        )
    lines.append(f"| **sum per step** | | | **{total:.1f}** | |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    """Measure, print the table and save ``bench/results/modules.json``."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=20, help="timed calls per part")
    ap.add_argument("--warmup", type=int, default=60, help="exploring steps before timing")
    args = ap.parse_args(argv)
    rows, pairs = measure(args.repeats, args.warmup)
    text = table(rows)
    print(text)
    for p in pairs:
        print(
            f"{p['pair']}: {p['first_ms']:.1f} and {p['second_ms']:.1f} ms alone, "
            f"{p['together_ms']:.1f} ms on two threads (hidden share {p['hidden']:.2f})"
        )
    write_json_atomic(
        RESULTS / "modules.json",
        {
            "name": "modules",
            "measured": measured(),
            "machine": machine(),
            "parts": rows,
            "threads": pairs,
            "command": f"python -m bench.modules_bench --repeats {args.repeats} "
            f"--warmup {args.warmup}",
            "statistic": "median process CPU time of one call; threads: median wall time",
        },
    )


if __name__ == "__main__":
    main(sys.argv[1:])
