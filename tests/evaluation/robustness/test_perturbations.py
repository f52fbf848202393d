"""The perturbation kinds, the SPEC syntax, and the observation perturbations' effects."""

from __future__ import annotations

import numpy as np
import pytest

from qnm_hw.core.errors import ConfigError
from qnm_hw.env import forest_uav_v0
from qnm_hw.env.config import TINY_KWARGS
from qnm_hw.env.layout import OBS_LAYOUT
from qnm_hw.evaluation.robustness.perceive import (
    HIGH,
    LOW,
    NOTHING,
    RANGE,
    Dropout,
    GaussianNoise,
    Stale,
    field_mask,
)
from qnm_hw.evaluation.robustness.perturbations import (
    KINDS,
    ObsDropout,
    ObsNoise,
    ObsStale,
    Perturbation,
    parse_spec,
)


@pytest.fixture(scope="module")
def observations():
    """Observations of a few hundred agent-steps of the tiny forest (random actions)."""
    env = forest_uav_v0.parallel_env(**TINY_KWARGS)
    rng = np.random.default_rng(0)
    out = []
    for seed in range(6):
        env.reset(seed=seed)
        for _ in range(env.max_cycles):
            out.append(env.observe_all())
            env.step_array(rng.integers(0, 9, env.n_agents))
    return np.concatenate(out)  # [360, 41]


def test_the_union_is_the_registry_and_every_kind_is_bounded():
    from typing import get_args

    members = get_args(get_args(Perturbation)[0])
    assert sorted(KINDS) == sorted(m.model_fields["kind"].default for m in members)
    assert len(KINDS) == 13
    for kind, model in KINDS.items():
        assert model.target in ("observation", "transition", "quantum", "neuromorphic"), kind
        assert 0 < model.maximum <= 1e6 and model.unit


def test_spec_syntax_sweeps_options_and_compositions():
    sweep = parse_spec("obs-noise:0.05,0.1,0.2")
    assert [c.strength for c in sweep.conditions] == [0.05, 0.1, 0.2] and sweep.label == "obs-noise"
    fgsm = parse_spec("adversarial:0.05:steps=1:seed=3").conditions[0].perturbations[0]
    assert (fgsm.steps, fgsm.seed, fgsm.queries) == (1, 3, 64)
    drop = parse_spec("obs-dropout:0.2:fields=obstacle_proximity/agent_proximity")
    assert drop.conditions[0].perturbations[0].fields == ("obstacle_proximity", "agent_proximity")
    both = parse_spec("obs-noise:0.1+actuator-noise:0.1,0.3")
    assert [c.label for c in both.conditions] == [
        "obs-noise:0.1+actuator-noise:0.1",
        "obs-noise:0.1+actuator-noise:0.3",
    ]
    wind = parse_spec("wind:0.2:direction=x++obs-stale:2").conditions[0]
    assert [p.kind for p in wind.perturbations] == ["wind", "obs-stale"]
    assert parse_spec(both.conditions[1].label).conditions[0] == both.conditions[1]  # round trip


@pytest.mark.parametrize(
    "spec, needle",
    [
        ("bogus:1", "unknown perturbation kind 'bogus'"),
        ("obs-noise:-0.1", "greater than or equal to 0"),
        ("obs-noise:nan", "finite"),
        ("obs-noise:inf", "finite"),
        ("obs-noise", "needs strengths"),
        ("obs-noise:abc", "not a number"),
        ("obs-stale:1.5", "whole number"),
        ("actuator-noise:2", "at most 1"),
        ("quantum-noise:0", "> 0"),
        ("obs-noise:0.1:bogus=1", "unknown key"),
        ("obs-noise:0.1:fields=nose", "unknown observation field"),
        ("obs-noise:0.1+obs-noise:0.2", "each kind once"),
        ("obs-noise:0.1,0.2+wind:0.1,0.2,0.3", "same number"),
        ("weight-noise:0.1:seed=1+timing-jitter:2", "one seed"),
    ],
)
def test_bad_specs_are_one_line_config_errors(spec, needle):
    with pytest.raises(ConfigError) as err:
        parse_spec(spec)
    assert needle in str(err.value) and "\n" not in str(err.value)


def test_noise_at_strength_zero_is_the_observation_itself(observations):
    op = GaussianNoise(ObsNoise(strength=0.0))
    np.testing.assert_array_equal(op.apply(observations, np.random.default_rng(1)), observations)


def test_noise_changes_only_its_fields_within_bounds_at_sigma_times_range(observations):
    op = GaussianNoise(ObsNoise(strength=0.05, fields=("velocity", "position")))
    out = op.apply(observations, np.random.default_rng(2))
    mask = field_mask(("velocity", "position"))
    np.testing.assert_array_equal(out[:, ~mask], observations[:, ~mask])
    assert ((out >= LOW) & (out <= HIGH)).all()
    inner = (observations > LOW + 0.2 * RANGE) & (observations < HIGH - 0.2 * RANGE) & mask
    sd = (out - observations)[inner].std()  # away from the bounds the noise is unclipped
    assert sd == pytest.approx(0.05 * RANGE[OBS_LAYOUT["velocity"]][0], rel=0.25)


def test_dropout_blanks_whole_sensors_to_nothing_and_nothing_else(observations):
    p = 0.3
    op = Dropout(ObsDropout(strength=p, fields=("obstacle_proximity", "target_distance")))
    out = op.apply(observations, np.random.default_rng(3))
    changed = out != observations
    allowed = field_mask(("obstacle_proximity", "target_distance"))
    assert not changed[:, ~allowed].any()
    np.testing.assert_array_equal(out[changed], np.broadcast_to(NOTHING, out.shape)[changed])
    td = OBS_LAYOUT["target_distance"].start
    read = observations[:, td] != 1.0  # a reading other than "none"
    assert abs((out[read, td] == 1.0).mean() - p) < 0.1  # ~260 readings: SD of the rate 0.03


def test_dropout_rate_of_rays_is_p():
    obs = np.full((2000, 41), 0.5, dtype=np.float32)  # every sensor reads something
    out = Dropout(ObsDropout(strength=0.25, fields=("agent_proximity",))).apply(
        obs, np.random.default_rng(4)
    )
    rays = out[:, OBS_LAYOUT["agent_proximity"]]
    assert set(np.unique(rays)) == {0.0, 0.5}
    assert abs((rays == 0).mean() - 0.25) < 0.02
    # rays drop one by one, not as a field
    assert 0 < ((rays == 0).sum(axis=1) == 1).mean() < 1


def test_stale_holds_each_reading_for_k_further_steps(observations):
    op = Stale(ObsStale(strength=2))
    steps = [observations[i : i + 2] for i in range(0, 14, 2)]
    op.begin(steps[0])
    seen = [steps[0]] + [op.apply(o, np.random.default_rng(0)) for o in steps[1:]]
    held_from = [0, 0, 0, 3, 3, 3, 6]
    for got, src in zip(seen, held_from, strict=True):
        np.testing.assert_array_equal(got, steps[src])
