"""The sweep benchmark's full-size model splits a sweep's cost into fixed and per-episode parts."""

import pytest

from bench.sweep_bench import FULL_EPISODES, FULL_SEEDS, full_size


def test_the_full_size_model_is_fixed_plus_200_episodes_scaled_to_10_seeds():
    # 10 s at 1 episode, 14 s at 3: 2 s per episode, 8 s fixed; 2 seeds measured.
    got = full_size({3: 14.0, 1: 10.0}, seeds=2)
    assert got == pytest.approx(FULL_SEEDS / 2 * (8.0 + FULL_EPISODES * 2.0))
    # A sweep with no per-episode cost models as its fixed cost alone.
    assert full_size({1: 5.0, 4: 5.0}, seeds=FULL_SEEDS) == pytest.approx(5.0)


def test_each_rows_training_episode_time_is_the_mean_over_its_seeds_episodes(tmp_path):
    from bench.sweep_bench import episode_seconds

    for row, seed, times in (("hybrid", 0, (1.0, 3.0)), ("hybrid", 1, (2.0,)), ("vdn", 0, (0.5,))):
        folder = tmp_path / "runs" / row / f"seed-{seed}"
        folder.mkdir(parents=True)
        lines = ["episode,return,episode_time_s", *(f"{i},0,{t}" for i, t in enumerate(times))]
        (folder / "metrics.csv").write_text("\n".join(lines) + "\n")
    assert episode_seconds(tmp_path) == {"hybrid": pytest.approx(2.0), "vdn": pytest.approx(0.5)}


def test_the_sweeps_config_makes_the_hybrid_learn_from_its_second_episode(tmp_path):
    from bench.sweep_bench import _pin
    from qnm_hw.core.config import load_config
    from qnm_hw.hybrid.config import neuro_of

    pin = tmp_path / "pin.toml"
    pin.write_text(_pin("paper"))
    config = load_config(config_file=pin, overrides={"algo": "hybrid"})
    assert config.preset == "paper" and config.train.eval_every == 10
    neuro = neuro_of(config)
    assert (neuro.demo_episodes, neuro.pretrain_updates) == (1, 100)  # the paper: 10 and 1,000
