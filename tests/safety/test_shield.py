"""The shield (qnm_hw.safety.shield): known answers, and safe moves in the real forest."""

import numpy as np

from qnm_hw.env import forest_uav_v0
from qnm_hw.env.layout import DIRECTION_ACTIONS, OBS_DIM, OBS_LAYOUT
from qnm_hw.safety.shield import Shield, replace_unsafe, unsafe_actions


def _move_violations(seed: int, steps: int = 300) -> tuple[int, int]:
    """A lone UAV with no moving obstacles, random actions: violations after shield-safe moves.

    Returns ``(safe moves taken, those that still violated: collision, no-fly or velocity)``.
    """
    env = forest_uav_v0.parallel_env(n_agents=1, n_dynamic_obstacles=0, max_cycles=steps)
    cfg = env.unwrapped.config
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    obs = env.unwrapped.observe_all()
    safe_moves = bad = 0
    for _ in range(steps):
        unsafe = unsafe_actions(
            obs, sensor_radius=cfg.sensor_radius, v_max=cfg.v_max, v_safe=cfg.v_safe
        )[0]
        # Bias towards repeating a move so that speeds build up.
        a = int(rng.choice(DIRECTION_ACTIONS)) if rng.random() < 0.8 else 0
        obs, _, _, term, trunc = env.unwrapped.step_array(np.array([a]))
        code = int(env.unwrapped.violation_codes[0])
        if not unsafe[a] and a in DIRECTION_ACTIONS:
            safe_moves += 1
            # Collision (1) and no-fly (2) are predictable; velocity (4) cannot happen, as
            # the shield lets no move end faster than v_safe.
            bad += bool(code)
        if term.all() or trunc.all():
            break
    env.close()
    return safe_moves, bad


def test_shield_known_answers():
    obs = np.zeros((6, OBS_DIM), dtype=np.float32)
    k, v = OBS_LAYOUT["obstacle_proximity"].start, OBS_LAYOUT["velocity"].start
    obs[0, k + 0] = 0.5  # obstacle 2 cells along x+, at rest: a 1-cell move is safe
    obs[1, k + 0] = 0.5  # ... but at speed 1 along x+ a repeat advances 2 cells: collision
    obs[1, v] = 1 / 3
    obs[2, v + 1] = -1.0  # at v_max along y-: repeating overspeeds
    obs[3, OBS_LAYOUT["nofly_proximity"].start + 4] = 0.75  # no-fly margin adjacent above
    obs[4, OBS_LAYOUT["agent_proximity"].start + 2] = 0.5  # a UAV 2 cells along y+
    obs[5, v] = 1 / 3  # speed 1 along x+, nothing in sight: a repeat ends above v_safe = 1
    un = unsafe_actions(obs, sensor_radius=3, v_max=3, v_safe=1)
    x_pos, y_neg, y_pos, z_pos = (DIRECTION_ACTIONS[i] for i in (0, 3, 2, 4))
    assert not un[0, x_pos] and un[1, x_pos]
    assert un[2, y_neg] and not un[2, y_pos]
    assert un[3, z_pos] and un[4, y_pos] and un[5, x_pos]
    assert not un[:, [0, 7, 8]].any()  # hover, land, evade are never unsafe
    assert un.sum() == 5  # one unsafe move in each of rows 1-5
    # With v_safe = v_max speeding up is no violation: row 5's repeat (to speed 2) is safe.
    assert not unsafe_actions(obs, sensor_radius=3, v_max=3, v_safe=3)[5].any()


def test_shield_safe_moves_never_collide_or_enter_no_fly_in_the_real_forest():
    total = bad = 0
    for seed in range(3):
        n, b = _move_violations(seed)
        total, bad = total + n, bad + b
    assert total > 300  # the check saw many moves the shield allowed
    assert bad == 0


def test_replace_unsafe_takes_the_best_ranked_safe_action():
    unsafe = np.zeros((3, 9), dtype=bool)
    unsafe[0, 1] = unsafe[1, [1, 3]] = True
    ranking = np.array([[0, 5, 4, 0, 0, 0, 0, 0, 0], [0, 5, 1, 9, 0, 0, 0, 0, 0], [0] * 9], float)
    executed, vetoed = replace_unsafe(unsafe, np.array([1, 3, 2]), ranking)
    assert vetoed.tolist() == [True, True, False]
    assert executed.tolist() == [2, 2, 2]  # the best safe one; an allowed proposal stays


def test_the_shield_object_reads_the_environments_limits():
    obs = np.zeros((1, OBS_DIM), dtype=np.float32)
    obs[0, OBS_LAYOUT["velocity"].start] = 1 / 3  # speed 1 along x+: a repeat ends at 2
    x_pos = DIRECTION_ACTIONS[0]
    assert Shield(v_safe=1).unsafe(obs)[0, x_pos] and not Shield(v_safe=3).unsafe(obs)[0, x_pos]
    executed, vetoed = Shield(v_safe=1).apply(obs, np.array([x_pos]), np.ones((1, 9)))
    assert vetoed[0] and executed[0] == 0  # ranking all equal: hover, the lowest index
