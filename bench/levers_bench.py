"""Levers on a paper-preset step, each timed against its alternative in the same process.

The README's levers table says which speed-ups were kept and which were not. This bench
re-measures those whose alternative still runs from a library option (the rejected levers' own
code is not kept): on the paper preset's hybrid, warmed up as in :mod:`bench.modules_bench`,
each lever's two sides are called in alternation for ``--repeats`` rounds (so drift in the
machine's speed hits both alike) and each side's median wall and process CPU time is kept.
"ours" is what the code does, "peer" the alternative; ratio = peer / ours (above 1: ours is
faster). ``same_values`` records whether the two sides compute the same numbers, bit for bit,
on the same inputs (max_abs_diff where they do not).

* **one thread per library** (kept, :mod:`qnm_hw.core.threads`): the planner's exact
  distribution for 10 agents against numpy's default of one BLAS thread per core;
* **Aer's parallel experiments** (rejected): the plans' 10 parameter sets on 2 threads
  (``max_parallel_experiments = max_parallel_threads = 2``) against one;
* **the noise model serialised once** (kept, ``SerialisedOnceNoiseModel``): Aer's own
  ``NoiseModel`` with the same errors (``noise_model_from_device(serialise_once=False)``),
  which Aer turns into JSON on every ``run`` (qiskit-aer #2379);
* **``torch.inference_mode``** (kept) for the target network's window against ``no_grad``;
* **``torch.compile``** (rejected; inductor on the CPU, skipped with ``--no-compile``): the
  online network compiled, its Q-values compared before either side learns, then up to 100
  updates of both in lockstep (the first whose losses differ is recorded), the DQN update timed
  after the first compiled update, whose seconds (the compile; inductor caches it on disk,
  so a later process compiles faster) are recorded.

Usage: ``.venv/bin/python -m bench.levers_bench [--repeats 30] [--warmup 60] [--no-compile]``;
writes ``bench/results/levers.json``.
"""

from __future__ import annotations

import argparse
import copy
import os
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import torch
from threadpoolctl import threadpool_limits

from bench.common import interleaved_ms, save_result
from bench.modules_bench import warm_up
from qnm_hw.core.config import load_config
from qnm_hw.hardware.quantum.aer import noise_model_from_device
from qnm_hw.runs.driver import env_spec, make_algorithm, make_env


def paired(ours: Callable[[], Any], peer: Callable[[], Any], repeats: int) -> dict[str, float]:
    """Median wall and CPU ms of each side, the two called in turn after one warm-up call each."""
    got = interleaved_ms({"ours": ours, "peer": peer}, repeats)
    return {f"{side}_{clock}": ms for side, t in got.items() for clock, ms in t.items()}


def compared(a: Any, b: Any) -> dict[str, Any]:
    """Whether two results are equal bit for bit, and their largest difference."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return {"same_values": bool(np.array_equal(a, b)), "max_abs_diff": float(np.abs(a - b).max())}


@contextmanager
def aer_options(simulator: Any, **options: Any) -> Iterator[None]:
    """``simulator`` with ``options`` set for the block, its own values restored after."""
    before = {k: getattr(simulator.options, k) for k in options}
    simulator.set_options(**options)
    try:
        yield
    finally:
        simulator.set_options(**before)


def _under(cm_factory: Callable[[], Any], fn: Callable[[], Any]) -> Callable[[], Any]:
    """``fn`` called inside a fresh context manager from ``cm_factory``."""

    def call() -> Any:
        with cm_factory():
            return fn()

    return call


def thread_lever(algo: Any, inp: Any, repeats: int) -> dict[str, Any]:
    """The exact distribution with one BLAS thread (the run's) against one per core."""
    ours = lambda: algo.planner.distribution(inp)  # noqa: E731
    peer = _under(lambda: threadpool_limits(limits=os.cpu_count(), user_api="blas"), ours)
    return {
        "lever": "one thread per library: the planner's exact distribution (10 agents)",
        "peer_name": f"numpy's default, {os.cpu_count()} BLAS threads",
        "kept": True,
        **paired(ours, peer, repeats),
        **compared(ours(), peer()),
    }


def aer_levers(algo: Any, inp: Any, repeats: int) -> list[dict[str, Any]]:
    """Aer's parallel experiments and its stock noise model, against the run's backend."""
    backend, planner = algo.qbackend, algo.planner
    sim = backend.simulator
    plans = lambda: planner.sample(inp, backend, 500, mitigation=algo.mitigation)  # noqa: E731
    probs = lambda: backend.probabilities(planner.template, planner.angles(inp))  # noqa: E731
    two = lambda: aer_options(sim, max_parallel_experiments=2, max_parallel_threads=2)  # noqa: E731
    stock = noise_model_from_device(backend.device, serialise_once=False)
    plain = lambda: aer_options(sim, noise_model=stock)  # noqa: E731
    return [
        {
            "lever": "Aer's experiments on one thread: the plans of 10 agents (aer-noisy)",
            "peer_name": "max_parallel_experiments = max_parallel_threads = 2",
            "kept": False,
            **paired(plans, _under(two, plans), repeats),
            **compared(probs(), _under(two, probs)()),
        },
        {
            "lever": "the noise model serialised once: the plans of 10 agents (aer-noisy)",
            "peer_name": "Aer's NoiseModel with the same errors",
            "kept": True,
            **paired(plans, _under(plain, plans), repeats),
            **compared(probs(), _under(plain, probs)()),
        },
    ]


def inference_lever(dqn: Any, nxt: torch.Tensor, repeats: int) -> dict[str, Any]:
    """The target network's window under ``inference_mode`` (the update's) against ``no_grad``."""
    ours = _under(torch.inference_mode, lambda: dqn.target(nxt, surrogate=False)[0])
    peer = _under(torch.no_grad, lambda: dqn.target(nxt, surrogate=False)[0])
    return {
        "lever": "the target network's window (32 rows) under torch.inference_mode",
        "peer_name": "torch.no_grad",
        "kept": True,
        **paired(ours, peer, repeats),
        **compared(ours(), peer()),
    }


def lockstep(a: Any, b: Any, updates: int) -> int | None:
    """The first of ``updates`` lockstep updates of two learners whose losses differ (None)."""
    for i in range(updates):
        if a.update() != b.update():
            return i
    return None


def compile_lever(dqn: Any, obs: torch.Tensor, repeats: int) -> dict[str, Any]:
    """The DQN update with eager networks against the online network ``torch.compile``d."""
    eager, compiled = copy.deepcopy(dqn), copy.deepcopy(dqn)
    # The online network only: compiled, the target's window under inference_mode fails a
    # guard Dynamo has just built ("This is a bug", torch 2.13), so the target stays eager.
    compiled.q.compile()
    # The Q-values of the same weights on the same rows, before either side learns.
    values = compared(eager.q(obs)[0].detach(), compiled.q(obs)[0].detach())
    t0 = time.perf_counter()
    compiled.update()
    first = time.perf_counter() - t0
    eager.update()  # the same step on both: the copies stay in lockstep
    return {
        "lever": "the spiking-DQN update with eager torch",
        "peer_name": "torch.compile (inductor) of the online network",
        "kept": False,
        "first_compile_s": first,
        "losses_differ_at_update": lockstep(eager, compiled, 100),
        **paired(eager.update, compiled.update, repeats),
        **values,
    }


def measure(repeats: int, warmup: int, with_compile: bool) -> list[dict[str, Any]]:
    """Every lever on one warmed-up paper-preset hybrid."""
    with tempfile.TemporaryDirectory(prefix="qnm-levers-") as tmp:
        cfg = load_config("paper", overrides={"out": str(Path(tmp) / "run")})
        env = make_env(cfg)
        algo = make_algorithm(cfg, env_spec(env))
        try:
            obs = warm_up(env, algo, warmup)
            inp = algo.planner.prepare(obs)
            batch, _ = algo.dqn._minibatch(False)
            obs_t, nxt_t = torch.from_numpy(batch["obs"]), torch.from_numpy(batch["next_obs"])
            levers = [thread_lever(algo, inp, repeats), *aer_levers(algo, inp, repeats)]
            levers.append(inference_lever(algo.dqn, nxt_t, repeats))
            if with_compile:
                levers.append(compile_lever(algo.dqn, obs_t, repeats))
        finally:
            algo.close()
            env.close()
    return levers


def rows(levers: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The summary rows: each lever in wall and in CPU time."""
    out = []
    for lv in levers:
        for clock, unit in (("wall", "ms"), ("cpu", "CPU ms")):
            ours, peer = lv[f"ours_{clock}"], lv[f"peer_{clock}"]
            out.append(
                {
                    "case": f"{lv['lever']} ({clock})",
                    "ours": ours,
                    "peer": peer,
                    "peer_name": lv["peer_name"],
                    "ratio": peer / ours,
                    "unit": unit,
                }
            )
    return out


def main(argv: list[str] | None = None) -> None:
    """Measure, print and save ``bench/results/levers.json``."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=30, help="alternating rounds per lever")
    ap.add_argument("--warmup", type=int, default=60, help="exploring steps before timing")
    ap.add_argument("--no-compile", action="store_true", help="skip torch.compile (~2 min)")
    args = ap.parse_args(argv)
    if args.repeats < 1 or args.warmup < 1:
        ap.error("--repeats and --warmup must be at least 1")
    levers = measure(args.repeats, args.warmup, not args.no_compile)
    for lv in levers:
        print(
            f"{lv['lever']}: {lv['ours_wall']:.3f} ms (CPU {lv['ours_cpu']:.3f}) against "
            f"{lv['peer_name']} {lv['peer_wall']:.3f} ms (CPU {lv['peer_cpu']:.3f}); "
            f"same values: {lv['same_values']} (max diff {lv['max_abs_diff']:.3g})"
        )
    command = f"python -m bench.levers_bench --repeats {args.repeats} --warmup {args.warmup}"
    save_result(
        "levers",
        rows(levers),
        levers=levers,
        command=command + (" --no-compile" if args.no_compile else ""),
        statistic="median of alternating calls (wall and process CPU time, all threads)",
    )


if __name__ == "__main__":
    main(sys.argv[1:])
