"""Each baseline learns on the tiny easy instance: it beats the uniform-random policy on coverage.

Through the real entry point (:func:`qnm_hw.runs.driver.train`), with the algorithm's default
hyperparameters unless said; evaluation is the final greedy evaluation on 5 fixed episodes,
the same episodes for the learner and for ``random`` (same master seed).
Budgets (chosen so each test stays under about 30 s on 2 shared cores): VDN, QMIX and
VDN+DQN (VDN+SNN's dense twin, at its default settings) 30 episodes; MAPPO 100 (on-policy:
one PPO update per episode); MADDPG 150 on seed 1 (its deterministic greedy policy needs the
most updates; seed 0 needs 300: slow test), with its source's batch 1024 but an update every
10 steps (:data:`MADDPG_HERE`); VDN+SNN 30 with Adam lr 3e-3 on seed 1 (its default 1e-3, the
paper's, needs about 60 episodes here: slow test, seeds 0 and 2).
"""

from __future__ import annotations

import csv

import numpy as np
import pytest

from qnm_hw.runs.driver import train

#: MADDPG's source cadence (an update every 100 steps) makes ~35 updates in 150 tiny episodes
#: and ~80 in 300: measured below random there (coverage 0.32 vs 0.42, seed 0, 300 episodes);
#: every 10 steps it learns (0.63). Which cadence the paper preset gets is the protocol's
#: tuning's to decide (bench/results/protocol/fair-instrument.toml).
MADDPG_HERE = {"algorithms": {"maddpg": {"update_every": 10}}}


def _final_eval(run_dir, column="coverage"):
    with open(run_dir / "eval.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    last = max(int(r["after_episode"]) for r in rows)
    return np.array([float(r[column]) for r in rows if int(r["after_episode"]) == last])


def _coverage(tiny_config, tmp_path, algo, episodes, seed=0, **tables):
    cfg = tiny_config(algo, episodes, seed=seed, out=str(tmp_path / algo), **tables)
    cfg.train.eval_episodes = 5
    cfg.train.eval_every = episodes
    return _final_eval(train(cfg))


@pytest.mark.parametrize(
    ("algo", "episodes", "seed", "tables"),
    [
        ("vdn", 30, 0, {}),
        ("qmix", 30, 0, {}),
        ("vdn-dqn", 30, 0, {}),
        # The longer learners run in `make test-slow` (21 s, 18 s, 6 s here).
        pytest.param("mappo", 100, 0, {}, marks=pytest.mark.slow),
        pytest.param("maddpg", 150, 1, MADDPG_HERE, marks=pytest.mark.slow),
        pytest.param(
            "vdn-snn", 30, 1, {"algorithms": {"vdn-snn": {"lr": 3e-3}}}, marks=pytest.mark.slow
        ),
    ],
)
def test_baseline_beats_random_on_coverage(tiny_config, tmp_path, algo, episodes, seed, tables):
    learned = _coverage(tiny_config, tmp_path, algo, episodes, seed=seed, **tables)
    rand = _coverage(tiny_config, tmp_path, "random", 1, seed=seed)
    assert len(learned) == len(rand) == 5
    assert learned.mean() > rand.mean() + 0.03, (learned, rand)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 2])
def test_vdn_snn_learns_with_its_default_learning_rate(tiny_config, tmp_path, seed):
    learned = _coverage(tiny_config, tmp_path, "vdn-snn", 60, seed=seed)
    rand = _coverage(tiny_config, tmp_path, "random", 1, seed=seed)
    assert learned.mean() > rand.mean() + 0.03, (learned, rand)


@pytest.mark.slow
def test_maddpg_learns_on_seed_0_with_a_longer_budget(tiny_config, tmp_path):
    learned = _coverage(tiny_config, tmp_path, "maddpg", 300, seed=0, **MADDPG_HERE)
    rand = _coverage(tiny_config, tmp_path, "random", 1, seed=0)
    assert learned.mean() > rand.mean() + 0.03, (learned, rand)
