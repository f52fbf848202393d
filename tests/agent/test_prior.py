import numpy as np
import pytest

from qnm_hw.agent import prior
from qnm_hw.core.errors import ValidationError
from qnm_hw.env.layout import ACTIONS, OBS_DIM, OBS_LAYOUT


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
