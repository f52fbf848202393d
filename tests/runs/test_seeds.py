"""Evaluation episodes never replay a training episode."""

from qnm_hw.core.config import load_config
from qnm_hw.runs.driver import episode_seed


def test_evaluation_seeds_are_disjoint_from_training_seeds():
    cfg = load_config("paper")
    assert cfg.train.eval_episodes >= 10
    for master in range(3):
        train = {episode_seed(master, k) for k in range(cfg.train.episodes)}
        evals = {episode_seed(master, k, evaluation=True) for k in range(cfg.train.eval_episodes)}
        assert len(evals) == cfg.train.eval_episodes
        assert not train & evals
