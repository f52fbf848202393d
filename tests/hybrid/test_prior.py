import numpy as np
import pytest

from qnm_hw.core.config import load_config
from qnm_hw.core.errors import ValidationError
from qnm_hw.env.layout import ACTIONS, OBS_DIM, OBS_LAYOUT
from qnm_hw.runs.driver import episode_seed, make_env
from qnm_hw.safety import prior


def _obs(**fields):
    o = np.zeros((1, OBS_DIM), dtype=np.float32)
    o[0, OBS_LAYOUT["energy"]] = 1.0
    o[0, OBS_LAYOUT["depth"]] = 0.5
    for name, value in fields.items():
        o[0, OBS_LAYOUT[name]] = value
    return o


def test_goes_towards_the_target():
    a = prior.prior_actions(_obs(target_direction=[0.0, -1.0, 0.0]))
    assert ACTIONS[a[0]] == "y-"


def test_turns_away_from_a_no_fly_zone_on_the_target_side():
    o = _obs(target_direction=[1.0, 0.0, 0.0], nofly_proximity=[0.5, 0, 0, 0, 0, 0])
    assert ACTIONS[prior.prior_actions(o)[0]] != "x+"


def test_evades_a_very_close_threat():
    o = _obs(obstacle_proximity=[0.9, 0.9, 0.9, 0.9, 0, 0])
    assert ACTIONS[prior.prior_actions(o)[0]] == "evade"


def test_lands_when_energy_is_spent():
    assert ACTIONS[prior.prior_actions(_obs(energy=0.01))[0]] == "land"


def test_distribution_is_normalised_and_peaks_at_the_action():
    o = np.repeat(_obs(target_direction=[1.0, 0.0, 0.0]), 3, axis=0)
    p = prior.action_distribution(o)
    np.testing.assert_allclose(p.sum(axis=1), 1.0)
    assert (p.argmax(axis=1) == prior.prior_actions(o)).all()


@pytest.mark.parametrize("bad", [np.zeros((2, 5)), np.full((1, OBS_DIM), np.nan)])
def test_bad_observations(bad):
    with pytest.raises(ValidationError):
        prior.action_scores(bad)


def test_never_moves_into_an_adjacent_obstacle_or_towards_a_close_uav():
    o = _obs(target_direction=[1.0, 0.0, 0.0], velocity=[0.33, 0, 0])
    assert ACTIONS[prior.prior_actions(o)[0]] == "x+"
    o[0, OBS_LAYOUT["obstacle_proximity"].start] = 0.75  # the next cell along x+ is solid
    assert ACTIONS[prior.prior_actions(o)[0]] != "x+"
    o = _obs(target_direction=[1.0, 0.0, 0.0], velocity=[0.33, 0, 0])
    o[0, OBS_LAYOUT["agent_proximity"].start] = 0.5  # a UAV two cells ahead
    assert ACTIONS[prior.prior_actions(o)[0]] != "x+"


def test_a_uav_at_rest_yields_by_lot_and_a_moving_one_does_not():
    o = np.repeat(_obs(target_direction=[1.0, 0.0, 0.0]), 200, axis=0)
    o[:, OBS_LAYOUT["time"]] = (np.arange(200) / 200.0)[:, None]
    at_rest = prior.prior_actions(o)
    assert set(at_rest) == {ACTIONS.index("x+"), ACTIONS.index("hover")}
    assert 0.35 < np.mean(at_rest == ACTIONS.index("hover")) < 0.65
    o[:, OBS_LAYOUT["velocity"].start] = 0.33
    assert np.all(prior.prior_actions(o) == ACTIONS.index("x+"))


def test_safer_than_random_at_the_paper_preset():
    """The repaired prior violates less than a random policy (5 evaluation episodes, seed 0)."""
    env = make_env(load_config("paper"))
    rng = np.random.default_rng(0)
    rates = {"prior": [], "random": []}
    for name in rates:
        for k in range(5):
            env.reset(seed=episode_seed(0, k, evaluation=True))
            obs, alive = env.observe_all(), np.ones(10, dtype=bool)
            while alive.any():
                act = prior.prior_actions(obs) if name == "prior" else rng.integers(0, 9, 10)
                obs, _, _, term, trunc = env.step_array(act)
                alive = ~(term | trunc)
            rates[name].append(env.episode_metrics()["violation_rate"])
    assert np.mean(rates["prior"]) < 0.7 * np.mean(rates["random"]), rates
