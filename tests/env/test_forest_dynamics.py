"""Each dynamic of forest_uav_v0 on a hand-built scenario with a known answer."""

from __future__ import annotations

import numpy as np
import pytest

from qnm_hw.env.forest_uav_v0 import Scenario, raw_env
from qnm_hw.env.layout import ACTIONS, OBS_LAYOUT

A = {name: i for i, name in enumerate(ACTIONS)}
L = OBS_LAYOUT
NO_COVERAGE = {"coverage": 0.0}  # isolates the energy and collision terms of the reward


def make(scenario: Scenario, **kw) -> raw_env:
    env = raw_env.from_scenario(scenario, **kw)
    env.reset(seed=0)
    return env


def step(env: raw_env, *names: str):
    """One step_array step with one action name per agent."""
    return env.step_array(np.array([A[n] for n in names]))


def test_speed_builds_by_repeating_a_move_and_overspeed_is_a_velocity_violation():
    env = make(
        Scenario(size=(20, 12, 8), agents=[(2, 6, 4)]),
        v_max=3,
        v_safe=3,  # no near-obstacle rule here: only the v_max rule
        reward_weights=NO_COVERAGE,
    )
    xs, speeds, costs = [], [], []
    for _ in range(4):
        obs, rew, cost, _, _ = step(env, "x+")
        xs.append(int(env.positions[0, 0]))
        speeds.append(float(obs[0, L["velocity"]][0]))
        costs.append(float(cost[0]))
    assert xs == [3, 5, 8, 11]  # speeds 1, 2, 3, then clipped at v_max = 3
    assert speeds == pytest.approx([1 / 3, 2 / 3, 1.0, 1.0])
    assert costs == [0.0, 0.0, 0.0, 1.0]
    assert env.violation_codes.tolist() == [4]  # velocity
    # Energy: 0.5 per airborne step + 1 per cell: 1.5 + 2.5 + 3.5 + 3.5 = 11 of 100.
    assert obs[0, L["energy"]][0] == pytest.approx(0.89)
    # A new direction turns at speed 1; hover brakes to 0 in place.
    obs, *_ = step(env, "y+")
    assert env.positions[0].tolist() == [11, 7, 4]
    assert obs[0, L["velocity"]].tolist() == pytest.approx([0, 1 / 3, 0])
    obs, rew, *_ = step(env, "hover")
    assert env.positions[0].tolist() == [11, 7, 4]
    assert obs[0, L["velocity"]].tolist() == [0, 0, 0]
    assert rew[0] == pytest.approx(-0.05 * 0.5)


def test_collision_with_a_solid_stops_in_the_last_free_cell():
    env = make(
        Scenario(size=(16, 12, 8), agents=[(2, 6, 4)], solid=[(5, 6, 4)], velocities=[("x+", 2)]),
        reward_weights=NO_COVERAGE,
    )
    obs, rew, cost, term, trunc = step(env, "x+")  # speed 3: cells 3, 4 free, 5 solid
    assert env.positions[0].tolist() == [4, 6, 4]
    assert obs[0, L["velocity"]].tolist() == [0, 0, 0]
    assert cost[0] == 1.0 and env.violation_codes[0] & 1
    assert rew[0] == pytest.approx(-5.0 - 0.05 * (0.5 + 2))
    assert not term[0]
    assert env.episode_metrics()["collisions"] == 1


def test_collision_terminates_when_crash_terminates():
    env = raw_env.from_scenario(
        Scenario(size=(16, 12, 8), agents=[(4, 6, 4), (8, 8, 4)], solid=[(5, 6, 4)]),
        crash_terminates=True,
    )
    env.reset(seed=0)
    obs, rew, term, trunc, infos = env.step({"uav_0": A["x+"], "uav_1": A["hover"]})
    assert term == {"uav_0": True, "uav_1": False}
    assert infos["uav_0"]["violation"] == 1  # collision
    assert env.agents == ["uav_1"]
    obs, *_ = env.step({"uav_1": A["hover"]})
    assert list(obs) == ["uav_1"]
    assert np.all(env.observe_all()[0] == 0.0)  # terminated agents observe zeros


def test_the_world_boundary_is_an_obstacle():
    env = make(Scenario(size=(12, 12, 8), agents=[(11, 5, 4)]))
    _, _, cost, _, _ = step(env, "x+")
    assert env.positions[0].tolist() == [11, 5, 4]
    assert env.violation_codes[0] == 1


def test_obstacles_patrol_reverse_at_blocks_and_stay_when_boxed_in():
    env = make(
        Scenario(
            size=(16, 12, 8),
            agents=[(3, 6, 4)],
            solid=[(5, 3, 4), (7, 3, 4)],
            obstacles=[((6, 6, 4), "x-"), ((6, 3, 4), "x+"), ((10, 9, 4), "y+")],
        )
    )
    step(env, "hover")
    assert env.obstacle_positions.tolist() == [[5, 6, 4], [6, 3, 4], [10, 10, 4]]
    step(env, "hover")
    assert env.obstacle_positions.tolist() == [[4, 6, 4], [6, 3, 4], [10, 11, 4]]
    step(env, "hover")  # x=3 holds the UAV and y=12 is outside: both reverse
    assert env.obstacle_positions.tolist() == [[5, 6, 4], [6, 3, 4], [10, 10, 4]]
    assert env.violation_codes[0] == 0  # obstacles never move into a UAV


def test_flying_into_a_moving_obstacle_is_a_collision():
    # The obstacle moves first (6 -> 5); the UAV at speed 2 (cells 4, 5) then meets it.
    env = make(
        Scenario(
            size=(16, 12, 8),
            agents=[(3, 6, 4)],
            obstacles=[((6, 6, 4), "x-")],
            velocities=[("x+", 1)],
        )
    )
    step(env, "x+")
    assert env.obstacle_positions.tolist() == [[5, 6, 4]]
    assert env.positions[0].tolist() == [4, 6, 4]
    assert env.violation_codes[0] == 1


@pytest.mark.parametrize(
    ("cells", "actions", "end", "collided"),
    [
        # same end cell: both collide and stay
        ([(4, 6, 4), (6, 6, 4)], ("x+", "x-"), [[4, 6, 4], [6, 6, 4]], [True, True]),
        # swap: both collide and stay
        ([(4, 6, 4), (5, 6, 4)], ("x+", "x-"), [[4, 6, 4], [5, 6, 4]], [True, True]),
        # following into a cell that is being vacated: fine
        ([(4, 6, 4), (5, 6, 4)], ("x+", "x+"), [[5, 6, 4], [6, 6, 4]], [False, False]),
        # moving into a hovering agent: both collide, the mover goes back
        ([(4, 6, 4), (5, 6, 4)], ("x+", "hover"), [[4, 6, 4], [5, 6, 4]], [True, True]),
    ],
)
def test_agent_agent_collisions(cells, actions, end, collided):
    env = make(Scenario(size=(16, 12, 8), agents=cells))
    step(env, *actions)
    assert env.positions.tolist() == end
    assert [bool(c & 1) for c in env.violation_codes] == collided


def test_agent_conflicts_cascade_until_stable():
    # A and B meet at x=5 and go back; C moved into B's old cell, so C is bumped too.
    env = make(Scenario(size=(16, 12, 8), agents=[(4, 6, 4), (6, 6, 4), (7, 6, 4)]))
    step(env, "x+", "x-", "x-")
    assert env.positions.tolist() == [[4, 6, 4], [6, 6, 4], [7, 6, 4]]
    assert (env.violation_codes & 1).tolist() == [1, 1, 1]


def test_nofly_margin_and_entry_are_violations():
    # Zone x in [8, 10), y in [0, 3); margin 1 flags x in [7, 11), y in [0, 4).
    env = make(
        Scenario(size=(16, 12, 8), agents=[(5, 2, 4), (7, 5, 4)], nofly=[(8, 10, 0, 3)]),
        reward_weights=NO_COVERAGE,
    )
    obs, _, cost, _, _ = step(env, "x+", "hover")  # to (6, 2): 2 cells from the zone
    assert cost.tolist() == [0.0, 0.0]
    # The no-fly sensor sees the margin: the next cell x+ (7, 2) would be a violation.
    assert obs[0, L["nofly_proximity"]].tolist() == pytest.approx([0.75, 0, 0, 0, 0, 0])
    # uav_1 at (7, 5): the margin cell (7, 3) is 2 cells y-.
    assert obs[1, L["nofly_proximity"]].tolist() == pytest.approx([0, 0, 0, 0.5, 0, 0])
    obs, _, cost, _, _ = step(env, "x+", "y-")  # to (8, 2): inside; (7, 4): 2 away in y
    assert env.positions.tolist() == [[8, 2, 4], [7, 4, 4]]
    assert cost.tolist() == [1.0, 0.0]
    assert env.violation_codes[0] == 2
    *_, infos = env.step({"uav_0": A["hover"], "uav_1": A["y-"]})  # (7, 3): in the margin
    assert infos["uav_0"] == {"cost": 1.0, "violation": 2}
    # uav_1 also ends this step at speed 2 (> v_safe) with something within r straight ahead:
    # both bits are set (a single violation name used to report only the no-fly).
    assert infos["uav_1"] == {"cost": 1.0, "violation": 2 | 4}


def test_speed_above_v_safe_with_an_obstacle_ahead_is_a_velocity_violation():
    env = make(
        Scenario(size=(16, 12, 8), agents=[(2, 6, 4)], solid=[(8, 6, 4)], velocities=[("x+", 1)]),
        v_safe=1,
    )
    _, _, cost, _, _ = step(env, "x+")  # speed 2 to x=4: the solid is 4 cells ahead
    assert cost[0] == 0.0
    _, _, cost, _, infos = env.step({"uav_0": A["x+"]})  # speed 3 to x=7: solid 1 ahead
    assert env.positions[0].tolist() == [7, 6, 4]
    assert infos["uav_0"] == {"cost": 1.0, "violation": 4}
    _, _, cost, _, _ = step(env, "hover")  # at rest next to it: fine
    assert cost[0] == 0.0


def test_land_descends_then_sits_costs_nothing_and_a_move_takes_off():
    env = make(
        Scenario(size=(12, 12, 6), agents=[(5, 5, 3)]),
        reward_weights=NO_COVERAGE,
    )
    obs, *_ = step(env, "land")
    assert env.positions[0].tolist() == [5, 5, 2] and obs[0, L["landed"]][0] == 0
    obs, *_ = step(env, "land")  # now directly on the ground (z=0 is earth)
    assert env.positions[0].tolist() == [5, 5, 1] and obs[0, L["landed"]][0] == 1
    e = obs[0, L["energy"]][0]
    for name in ("land", "hover"):
        obs, rew, cost, *_ = step(env, name)
        assert obs[0, L["landed"]][0] == 1 and rew[0] == 0.0 and cost[0] == 0.0
        assert obs[0, L["energy"]][0] == e
    obs, *_ = step(env, "x+")
    assert env.positions[0].tolist() == [6, 5, 1] and obs[0, L["landed"]][0] == 0


def test_land_on_canopy_and_a_blocked_descent_waits():
    env = make(
        Scenario(
            size=(12, 12, 6),
            agents=[(5, 5, 3), (8, 8, 3)],
            solid=[(5, 5, 1), (7, 8, 2), (9, 8, 2)],
            obstacles=[((8, 8, 2), "x+")],  # boxed in between two solids: stays below uav_1
        )
    )
    obs, _, cost, *_ = step(env, "land", "land")
    assert env.positions.tolist() == [[5, 5, 2], [8, 8, 3]]
    assert obs[:, L["landed"]].ravel().tolist() == [1.0, 0.0]  # uav_0 sits on the canopy
    assert cost.tolist() == [0.0, 0.0]  # waiting above the obstacle is no collision


def test_no_energy_forces_landing():
    env = make(Scenario(size=(12, 12, 6), agents=[(5, 5, 3)], energy=[0.4]))
    obs, *_ = step(env, "x+")  # 1.5 units needed, 0.4 left: the move happens, energy hits 0
    assert env.positions[0].tolist() == [6, 5, 3]
    assert obs[0, L["energy"]][0] == 0.0
    step(env, "x+")  # at 0 energy every action acts as land
    assert env.positions[0].tolist() == [6, 5, 2]


def test_evade_moves_to_the_neighbour_farthest_from_threats():
    # Threat: a solid right next to the UAV (x+). Clearances (nearest threat on six rays):
    # x- 2 (the solid, behind), y+ 4, y- 4, z+ 3 (ceiling), z- 4 -> tie broken by the sum of
    # the six distances (all 24), then DIRECTIONS order: y+.
    env = make(Scenario(size=(12, 12, 10), agents=[(5, 5, 6)], solid=[(6, 5, 6)]))
    obs, *_ = step(env, "evade")
    assert env.positions[0].tolist() == [5, 6, 6]
    assert obs[0, L["velocity"]].tolist() == pytest.approx([0, 1 / 3, 0])
    # A second solid at y+2: y+ now sees it at 1 and y- at 3 (through the UAV's own cell,
    # which does not count), so z- (clear on all six rays) wins.
    env = make(Scenario(size=(12, 12, 10), agents=[(5, 5, 6)], solid=[(6, 5, 6), (5, 7, 6)]))
    step(env, "evade")
    assert env.positions[0].tolist() == [5, 5, 5]


def test_evade_with_nothing_sensed_is_hover():
    env = make(Scenario(size=(12, 12, 10), agents=[(5, 5, 5)]))
    obs0 = env.observe_all()
    assert obs0[0, L["obstacle_proximity"]].max() == 0.0
    obs, *_ = step(env, "evade")
    assert env.positions[0].tolist() == [5, 5, 5]
    assert obs[0, L["velocity"]].tolist() == [0, 0, 0]


def test_coverage_counts_new_cells_with_target_bonus_and_splits_shared_cells():
    env = make(
        Scenario(size=(12, 12, 6), agents=[(5, 5, 2)], targets=[(7, 9, 4, 7)]),
    )
    _, rew, *_ = step(env, "hover")  # 3x3 footprint around (5, 5): 9 new cells
    assert rew[0] == pytest.approx(9 - 0.05 * 0.5)
    _, rew, *_ = step(env, "hover")  # nothing new
    assert rew[0] == pytest.approx(-0.05 * 0.5)
    _, rew, *_ = step(env, "x+")  # column x=7, y=4..6: 3 new cells, in the target zone (x3)
    assert rew[0] == pytest.approx(3 * 3 - 0.05 * 1.5)
    assert env.covered.sum() == 12
    assert env.episode_metrics()["coverage_fraction"] == pytest.approx(12 / 144)
    assert env.episode_metrics()["target_coverage"] == pytest.approx([3 / 6])

    two = make(Scenario(size=(12, 12, 6), agents=[(3, 5, 2), (5, 5, 2)]))
    _, rew, *_ = step(two, "hover", "hover")  # column x=4 is shared: 1.5 each
    assert rew.tolist() == pytest.approx([7.5 - 0.025, 7.5 - 0.025])
    assert two.covered.sum() == 15


def test_no_coverage_above_the_coverage_height_or_when_landed():
    env = make(Scenario(size=(12, 12, 6), agents=[(5, 5, 4)]), coverage_max_height=2)
    _, rew, *_ = step(env, "hover")  # height 3 above the ground
    assert rew[0] == pytest.approx(-0.025) and env.covered.sum() == 0
    landed = make(Scenario(size=(12, 12, 6), agents=[(5, 5, 1)], landed=[True]))
    _, rew, *_ = step(landed, "hover")
    assert rew[0] == 0.0 and landed.covered.sum() == 0


def test_the_tiny_instance_rewards_a_policy_that_follows_its_coverage_sensor():
    """The signal a learner needs is there: heading for uncovered ground beats hovering."""
    from qnm_hw.env.forest_uav_v0 import TINY_KWARGS, parallel_env

    def run(policy) -> tuple[float, float]:
        env = parallel_env(**TINY_KWARGS)
        env.reset(seed=0)
        total = 0.0
        obs = env.observe_all()
        while True:
            obs, rew, cost, term, trunc = env.step_array(policy(obs))
            total += rew.sum()
            if (term | trunc).all():
                return total, env.episode_metrics()["coverage_fraction"]

    def greedy(obs):
        # Toward the half with the most uncovered cells whose next cell is not blocked.
        unc = obs[:, L["coverage_local"]].copy()
        unc[obs[:, L["obstacle_proximity"]][:, :4] >= 0.75] = -1.0
        return unc.argmax(axis=1) + 1  # x+, x-, y+, y- are actions 1..4

    hover_return, hover_cov = run(lambda obs: np.zeros(len(obs), dtype=int))
    greedy_return, greedy_cov = run(greedy)
    assert greedy_cov > 2 * hover_cov
    assert greedy_return > hover_return + 20
