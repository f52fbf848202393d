import numpy as np
import pytest

from qnm_hw.core.errors import ValidationError
from qnm_hw.env.layout import OBS_DIM, OBS_LAYOUT
from qnm_hw.hybrid.plans import (
    PLAN_FEATURE_DIM,
    SAFETY_THRESHOLD,
    decode_plan,
    plan_costs,
    plan_features,
    plan_prior,
    plan_risk,
)


def clear_obs(n=1):
    obs = np.zeros((n, OBS_DIM), dtype=np.float32)
    obs[:, OBS_LAYOUT["position"]] = [0.5, 0.5, 0.4]
    obs[:, OBS_LAYOUT["depth"]] = 0.4
    obs[:, OBS_LAYOUT["target_distance"]] = 1.0
    return obs


def test_decode_plan_bits_are_heading_altitude_caution():
    d = decode_plan(0b1_10_011)
    assert d["heading_index"] == 3 and d["heading_deg"] == 135
    assert d["altitude_band"] == 2 and d["caution"] is True
    assert d["label"] == "NW/mid-high/cautious"
    assert decode_plan(0)["heading"] == (1.0, 0.0)
    with pytest.raises(ValidationError):
        decode_plan(64)


def test_plan_features_encode_heading_altitude_caution():
    f = plan_features(np.array([0, 2, 0b111100]))
    assert f.shape == (3, PLAN_FEATURE_DIM) and f.dtype == np.float32
    np.testing.assert_allclose(f[0], [1, 0, 2 * 0.15 - 1, 0], atol=1e-6)
    np.testing.assert_allclose(f[1], [0, 1, 2 * 0.15 - 1, 0], atol=1e-6)
    np.testing.assert_allclose(f[2], [-1, 0, 2 * 0.9 - 1, 1], atol=1e-6)


def test_obstacle_next_cell_makes_headings_through_it_infeasible():
    obs = clear_obs()
    obs[0, OBS_LAYOUT["obstacle_proximity"].start + 0] = 0.75  # x+ at distance 1
    costs, feasible = plan_costs(obs)
    for z in range(64):
        d = decode_plan(z)
        assert feasible[0, z] == (d["heading"][0] <= 0), d["label"]
    assert costs.shape == (1, 64) and costs.dtype == np.float64
    assert plan_risk(obs)[0, 0] >= SAFETY_THRESHOLD


def test_nofly_zone_counts_one_cell_closer():
    obs = clear_obs()
    obs[0, OBS_LAYOUT["nofly_proximity"].start + 2] = 0.5  # y+ at distance 2
    _, feasible = plan_costs(obs)
    assert not feasible[0, 2]  # heading N
    assert feasible[0, 6]  # heading S


def test_climbing_into_canopy_is_infeasible_but_holding_is_not():
    obs = clear_obs()
    obs[0, OBS_LAYOUT["obstacle_proximity"].start + 4] = 0.75  # z+
    _, feasible = plan_costs(obs)
    # current height 0.4 = band 1 (hold); bands 2 and 3 climb.
    for z in range(64):
        band = decode_plan(z)["altitude_band"]
        assert feasible[0, z] == (band <= 1)


def test_utility_prefers_heading_to_target():
    obs = clear_obs()
    obs[0, OBS_LAYOUT["target_direction"]] = [0.0, -1.0, 0.0]
    costs, _ = plan_costs(obs)
    best = decode_plan(int(np.argmin(costs[0])))
    assert best["heading_index"] == 6  # S = -y
    assert best["caution"] is False  # nothing near: the prior says cruise


def test_all_infeasible_falls_back_to_least_risky_plans():
    obs = clear_obs()
    obs[0, OBS_LAYOUT["obstacle_proximity"]] = [1, 1, 1, 1, 1, 1]
    obs[0, OBS_LAYOUT["obstacle_proximity"].start + 3] = 0.9  # y- slightly less bad
    _, feasible = plan_costs(obs)
    assert feasible.any()
    risk = plan_risk(obs)
    np.testing.assert_array_equal(feasible[0], risk[0] <= risk[0].min() + 1e-12)


def test_prior_is_a_distribution_on_feasible_plans():
    obs = clear_obs(3)
    obs[1, OBS_LAYOUT["obstacle_proximity"].start] = 0.75
    costs, feasible = plan_costs(obs)
    q = plan_prior(costs, feasible)
    np.testing.assert_allclose(q.sum(1), 1.0)
    assert np.all(q[~feasible] == 0)


@pytest.mark.parametrize(
    "bad, needle",
    [
        (np.zeros((3, OBS_DIM - 1)), "shape"),
        (np.zeros(OBS_DIM), "shape"),
        (np.zeros((0, OBS_DIM)), "empty"),
        (np.full((2, OBS_DIM), np.nan), "non-finite"),
        ("obs", "numeric"),
    ],
)
def test_bad_observations_are_rejected(bad, needle):
    with pytest.raises(ValidationError, match=needle):
        plan_costs(bad)
