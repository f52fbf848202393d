"""Environment throughput: forest_uav_v0 vs PettingZoo MPE ``simple_spread`` (N=10).

Both run random actions for 10 agents through the same loop (actions drawn beforehand, a
reset whenever an episode ends), and we count agent-steps per second. Ours is measured through
the PettingZoo dict API and through the batched ``step_array``, with its default fixed forest
(``world_seed=0``) and with a new world every episode (``world_seed=None``); MPE through its
dict API. The machine is shared, so each figure is the best of REPEATS runs timed in process
CPU time (best-of as timeit does), and ours and MPE's alternate over ROUNDS rounds so both
see the same load.

MPE lives in the ``mpe2`` package, which pulls pygame-ce and (on a fresh resolver) numpy 2,
while qnm-hw pins numpy<2; so it runs in a separate virtualenv ``.venv-bench`` (created on
first use from the current Python, then ``pip install mpe2==MPE2_VERSION``), in a subprocess
of this run. mpe2 is pinned: its 1.2 release replaced ``simple_spread_v3`` by
``simple_spread_v4`` (same task; success on the last cycle now reads as termination, which
the loop's reset handles), so an unpinned fresh install broke the import.

Usage: ``.venv/bin/python -m bench.env_bench``
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
BENCH_VENV = ROOT / ".venv-bench"
N_AGENTS = 10
STEPS = 2000
REPEATS = 5
ROUNDS = 3
WARMUP = 200
#: The mpe2 release the peer runs (and the module name it ships the task under).
MPE2_VERSION = "1.2.0"


def run_dict(env: Any, actions: np.ndarray, n_steps: int) -> None:
    """The loop both sides run: one dict step per iteration, reset when no agent is left."""
    k = 0
    for _ in range(n_steps):
        if not env.agents:
            env.reset()
        agents = env.agents
        env.step(dict(zip(agents, actions[k % len(actions)][: len(agents)].tolist(), strict=True)))
        k += 1


def rate(fn: Callable[[int], None]) -> float:
    """Best agent-steps/s of ``fn(STEPS)`` over REPEATS runs, after a warm-up.

    Timed in process CPU time: on a shared machine, wall time also counts the moments the
    process waits for a core, which says more about the neighbours than about the code.
    """
    fn(WARMUP)
    best = 0.0
    for _ in range(REPEATS):
        t0 = time.process_time()
        fn(STEPS)
        best = max(best, STEPS * N_AGENTS / (time.process_time() - t0))
    return best


def _mpe_worker() -> None:
    """Runs inside .venv-bench: print MPE's rate and versions as one JSON line."""
    import mpe2
    import pettingzoo
    from mpe2 import simple_spread_v4

    env = simple_spread_v4.parallel_env(N=N_AGENTS, max_cycles=25)
    env.reset(seed=0)
    actions = np.random.default_rng(0).integers(0, 5, size=(4096, N_AGENTS))
    r = rate(lambda n: run_dict(env, actions, n))
    from importlib.metadata import version

    print(
        json.dumps(
            {
                "rate": r,
                "mpe2": version("mpe2"),
                "numpy": np.__version__,
                "pettingzoo": pettingzoo.__version__,
                "module": mpe2.__name__,
            }
        )
    )


def _bench_python() -> Path:
    """The interpreter of the bench virtualenv, creating it (with mpe2) if needed."""
    py = BENCH_VENV / "bin" / "python"
    check = (
        "from importlib.metadata import version; import mpe2.simple_spread_v4; "
        f"assert version('mpe2') == {MPE2_VERSION!r}"
    )
    probe = subprocess.run([py, "-c", check], capture_output=True) if py.exists() else None
    if probe is None or probe.returncode != 0:
        print(f"creating {BENCH_VENV} with mpe2=={MPE2_VERSION} (once) ...", flush=True)
        subprocess.run([sys.executable, "-m", "venv", str(BENCH_VENV)], check=True)
        pin = f"mpe2=={MPE2_VERSION}"
        subprocess.run([py, "-m", "pip", "install", "-q", pin], check=True)
    return py


def mpe_rate() -> dict[str, Any]:
    """Agent-steps/s of MPE simple_spread (N=10), measured in the bench virtualenv."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    out = subprocess.run(
        [_bench_python(), str(Path(__file__).resolve()), "--mpe-worker"],
        capture_output=True,
        text=True,
        check=True,
        env=env,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def ours_rates(world_seed: int | None = 0) -> dict[str, float]:
    """Agent-steps/s of forest_uav_v0 (40x40x10, 10 agents) via the dict API and step_array."""
    from qnm_hw.env import forest_uav_v0

    env = forest_uav_v0.parallel_env(n_agents=N_AGENTS, world_seed=world_seed)
    actions = np.random.default_rng(0).integers(0, 9, size=(4096, N_AGENTS))

    def run_array(n_steps: int) -> None:
        k = 0
        for _ in range(n_steps):
            _, _, _, term, trunc = env.step_array(actions[k % len(actions)])
            if (term | trunc).all():
                env.reset()
            k += 1

    env.reset(seed=0)
    dict_rate = rate(lambda n: run_dict(env, actions, n))
    env.reset(seed=0)
    array_rate = rate(run_array)
    return {"dict": dict_rate, "array": array_rate}


def main() -> None:
    from bench.common import save_result

    best: dict[str, float] = {}
    mpe: dict[str, Any] = {}
    for _ in range(ROUNDS):
        for key, value in ours_rates(0).items():
            best[key] = max(best.get(key, 0.0), value)
        for key, value in ours_rates(None).items():
            best[f"{key}_random_world"] = max(best.get(f"{key}_random_world", 0.0), value)
        m = mpe_rate()
        if m["rate"] > mpe.get("rate", 0.0):
            mpe = m
    peer = float(mpe["rate"])
    cases = [
        ("dict", "dict API, fixed forest (default)"),
        ("array", "step_array, fixed forest (default)"),
        ("dict_random_world", "dict API, new world every episode"),
        ("array_random_world", "step_array, new world every episode"),
    ]
    rows = [
        {
            "case": f"random actions, 10 agents, {label}",
            "ours": best[key],
            "peer": peer,
            "peer_name": "MPE simple_spread N=10, dict API",
            "ratio": best[key] / peer,
            "unit": "agent-steps/s",
        }
        for key, label in cases
    ]
    print(f"{'case':62s} {'ours':>9s} {'MPE':>8s} {'ratio':>7s}")
    for r in rows:
        print(f"{r['case']:62s} {r['ours']:9,.0f} {r['peer']:8,.0f} {r['ratio']:6.1f}x")
    path = save_result(
        "env",
        rows,
        ours_env="forest_uav_v0 (40x40x10, 10 agents, max_cycles=50), resets included",
        peer_env="mpe2 simple_spread_v3 N=10, max_cycles=25, resets included",
        peer_versions={k: v for k, v in mpe.items() if k != "rate"},
        steps=STEPS,
        repeats=REPEATS,
        rounds=ROUNDS,
        statistic="best of repeats and rounds, process CPU time",
    )
    print(f"wrote {path}")


if __name__ == "__main__":
    if sys.argv[1:] == ["--mpe-worker"]:
        _mpe_worker()
    else:
        main()
