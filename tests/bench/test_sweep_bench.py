"""The sweep benchmark's full-size model splits a sweep's cost into fixed and per-episode parts."""

import pytest

from bench.sweep_bench import FULL_EPISODES, FULL_SEEDS, full_size


def test_the_full_size_model_is_fixed_plus_200_episodes_scaled_to_10_seeds():
    # 10 s at 1 episode, 14 s at 3: 2 s per episode, 8 s fixed; 2 seeds measured.
    got = full_size({3: 14.0, 1: 10.0}, seeds=2)
    assert got == pytest.approx(FULL_SEEDS / 2 * (8.0 + FULL_EPISODES * 2.0))
    # A sweep with no per-episode cost models as its fixed cost alone.
    assert full_size({1: 5.0, 4: 5.0}, seeds=FULL_SEEDS) == pytest.approx(5.0)
