"""The observation split (issue 33 item 4): who sees which field, and the classical optimiser."""

from __future__ import annotations

import numpy as np
import pytest
from qiskit.quantum_info import SparsePauliOp

from qnm_hw.algorithms.base import EnvSpec
from qnm_hw.core.config import load_config
from qnm_hw.core.errors import ValidationError
from qnm_hw.env.layout import OBS_DIM, OBS_FIELDS, OBS_LAYOUT, field_indices, view_layout
from qnm_hw.hardware.quantum.ansatz import cost_terms, project_cost
from qnm_hw.hybrid.algorithm import learner_config
from qnm_hw.hybrid.planner import make_planner
from qnm_hw.hybrid.plans import PLAN_DX, plan_costs, plan_features, plan_prior
from qnm_hw.hybrid.policy import HybridPolicy, Step, build_planner
from qnm_hw.hybrid.split import NETWORK_FIELDS, PLANNER_FIELDS, observation_split
from qnm_hw.spiking.guard import default_guard
from qnm_hw.spiking.learner import initial_network
from tests.hybrid.conftest import random_obs

MISSION_ONLY = [f for f in PLANNER_FIELDS if f not in NETWORK_FIELDS]
REACTIVE_ONLY = [f for f in NETWORK_FIELDS if f not in PLANNER_FIELDS]
SHARED = [f for f in NETWORK_FIELDS if f in PLANNER_FIELDS]


def crafted(n: int = 3) -> np.ndarray:
    """Observations with a distinct value in every index (agent i, index j: 0.01 j + 0.1 i)."""
    obs = 0.01 * np.arange(OBS_DIM)[None, :] + 0.1 * np.arange(n)[:, None]
    obs[:, OBS_LAYOUT["obstacle_proximity"]] = 0.0  # every plan feasible before a perturbation
    obs[:, OBS_LAYOUT["nofly_proximity"]] = 0.0
    obs[:, OBS_LAYOUT["agent_proximity"]] = 0.2
    return np.clip(obs, 0.0, 1.0).astype(np.float32)


def perturbed(obs: np.ndarray, field: str) -> np.ndarray:
    out = obs.copy()
    out[:, OBS_LAYOUT[field]] = np.where(out[:, OBS_LAYOUT[field]] > 0.5, 0.05, 0.9)
    return out


def test_the_lists_partition_the_observation_as_documented():
    names = [name for name, _, _ in OBS_FIELDS]
    assert set(NETWORK_FIELDS) | set(PLANNER_FIELDS) == set(names)
    assert SHARED == ["position", "agent_proximity"]
    assert set(REACTIVE_ONLY) == {
        "velocity", "landed", "energy", "obstacle_proximity", "nofly_proximity", "depth"
    }  # fmt: skip


def test_the_split_network_gets_exactly_its_fields_then_the_plan():
    obs, z = crafted(), np.array([0, 17, 63])
    x = observation_split("split").network_inputs(obs, z)
    # Known answer: position, velocity, landed, energy (indices 0-7), time (8) dropped, the
    # three proximities and depth (9-27), nothing from temperature on (28-40); then the plan.
    want = np.concatenate([obs[:, 0:8], obs[:, 9:28], plan_features(z)], axis=1)
    assert x.shape == (3, 31) and x.dtype == np.float32
    np.testing.assert_array_equal(x, want)


def test_the_full_observation_is_what_it_was():
    obs, z = random_obs(4, seed=2), np.array([1, 2, 3, 4])
    full = observation_split("full")
    np.testing.assert_array_equal(
        full.network_inputs(obs, z), np.concatenate([obs, plan_features(z)], axis=1)
    )
    pl = make_planner("qaoa", n_agents=4)
    costs, feasible = plan_costs(obs)
    np.testing.assert_array_equal(pl.prepare(obs).costs, costs)
    np.testing.assert_array_equal(pl.prepare(obs).feasible, feasible)


@pytest.mark.parametrize("field", MISSION_ONLY)
def test_a_mission_field_changes_nothing_the_network_sees(field):
    split, obs, z = observation_split("split"), crafted(), np.array([5, 9, 40])
    before, after = split.network_inputs(obs, z), split.network_inputs(perturbed(obs, field), z)
    np.testing.assert_array_equal(before, after)
    assert not np.array_equal(split.planner_view(obs), split.planner_view(perturbed(obs, field)))


@pytest.mark.parametrize("field", REACTIVE_ONLY)
def test_a_reactive_field_changes_nothing_the_planner_sees(field):
    split, obs, z = observation_split("split"), crafted(), np.array([5, 9, 40])
    pl = make_planner("qaoa", n_agents=3, observation="split")
    a, b = pl.prepare(obs), pl.prepare(perturbed(obs, field))
    for part in ("costs", "features", "jacobian"):
        np.testing.assert_array_equal(getattr(a, part), getattr(b, part))
    np.testing.assert_array_equal(pl.angles(obs), pl.angles(perturbed(obs, field)))
    np.testing.assert_array_equal(
        split.planner_view(obs), split.planner_view(perturbed(obs, field))
    )
    assert not np.array_equal(
        split.network_inputs(obs, z), split.network_inputs(perturbed(obs, field), z)
    )


@pytest.mark.parametrize("field", SHARED)
def test_a_shared_field_reaches_both(field):
    split, obs, z = observation_split("split"), crafted(), np.array([5, 9, 40])
    pl = make_planner("qaoa", n_agents=3, observation="split")
    moved = perturbed(obs, field)
    assert not np.array_equal(split.network_inputs(obs, z), split.network_inputs(moved, z))
    assert not np.array_equal(pl.prepare(obs).costs, pl.prepare(moved).costs)


def test_feasibility_still_reads_the_obstacles_in_the_split():
    obs = crafted()
    obs[:, OBS_LAYOUT["obstacle_proximity"].start] = 0.75  # x+ blocked: dx > 0 plans infeasible
    pl = make_planner("qaoa", n_agents=3, observation="split")
    inp = pl.prepare(obs)
    assert not inp.feasible[:, PLAN_DX > 0].any() and inp.feasible[:, PLAN_DX <= 0].all()
    np.testing.assert_array_equal(inp.costs, pl.prepare(crafted()).costs)  # the cost did not move
    assert (pl.distribution(obs)[:, PLAN_DX > 0] == 0).all()


def test_the_classical_optimiser_is_the_ground_state_of_the_circuits_hamiltonian():
    obs = random_obs(6, seed=4)
    for mode in ("full", "split"):
        pl = make_planner("qaoa", n_agents=6, observation=mode)
        inp = pl.prepare(obs)
        coeff = project_cost(inp.costs, 6)
        for i in range(6):
            # Qiskit's labels read qubit 0 rightmost, as plans do (bit q = qubit q).
            paulis = [
                ("".join("Z" if q in t else "I" for q in reversed(range(6))), c)
                for t, c in zip(cost_terms(6), coeff[i], strict=True)
            ]
            diag = np.real(SparsePauliOp.from_list(paulis).to_matrix().diagonal())
            np.testing.assert_allclose(pl.encoded_costs(inp)[i], diag, atol=1e-12)
            want = np.flatnonzero(inp.feasible[i])[np.argmin(diag[inp.feasible[i]])]
            assert pl.optimal_plans(inp)[i] == want


def test_the_classical_plans_are_not_the_prior_argmax():
    """What ``plans = "classical"`` was (the prior's argmax) differs from the exact optimiser."""
    obs = random_obs(200, seed=5)
    pl = make_planner("qaoa", n_agents=200)
    inp = pl.prepare(obs)
    prior_z = plan_prior(inp.costs, inp.feasible).argmax(axis=1)
    assert (pl.optimal_plans(inp) != prior_z).mean() > 0.05


def split_policy(plans: str, n: int = 3) -> HybridPolicy:
    cfg = load_config(overrides={"quantum": {"observation": "split", "plans": plans}})
    spec = EnvSpec(n, OBS_DIM, OBS_DIM * n, 9, tuple(f"uav_{i}" for i in range(n)))
    return HybridPolicy(cfg, build_planner(cfg, n), initial_network(learner_config(cfg, spec)), n)


@pytest.mark.parametrize("plans", ["classical", "prior"])
def test_the_policys_classical_and_prior_modes_pick_those_plans(plans):
    policy, obs = split_policy(plans), random_obs(3, seed=6)
    inp = policy.planner.prepare(obs)
    prior = plan_prior(inp.costs, inp.feasible)
    z = policy._sample_plans(inp, prior, Step(3))
    want = policy.planner.optimal_plans(inp) if plans == "classical" else prior.argmax(axis=1)
    np.testing.assert_array_equal(z, want)


def test_the_split_network_is_31_wide_with_its_guard_on_the_right_inputs():
    policy = split_policy("circuit")
    net = policy.network
    assert net.n_in == 31 and policy.network_inputs(random_obs(3), np.zeros(3, int)).shape == (
        3,
        31,
    )
    lay = view_layout(NETWORK_FIELDS)
    guard = net.guard
    row = guard.labels.index("obstacle:x+")
    assert np.flatnonzero(guard.w_in[row]).tolist() == [lay["obstacle_proximity"].start] == [8]
    row = guard.labels.index("velocity:z-")
    assert guard.w_in[row, lay["velocity"].start + 2] == -1.0


def test_a_guard_needs_the_fields_it_reads():
    with pytest.raises(ValidationError, match="velocity"):
        default_guard(20, fields=("position", "obstacle_proximity", "nofly_proximity"))
    with pytest.raises(ValidationError, match="distinct names"):
        field_indices(("position", "not-a-field"))


def test_a_planner_state_of_the_other_observation_is_refused():
    state = make_planner("qaoa", n_agents=2, observation="split").state_dict()
    with pytest.raises(ValidationError, match="observation = 'split'"):
        make_planner("qaoa", n_agents=2).load_state_dict(state)
    old = make_planner("qaoa", n_agents=2).state_dict()
    del old["config"]["observation"]  # a state written before the split reads everything
    make_planner("qaoa", n_agents=2).load_state_dict(old)


def test_an_unknown_observation_mode_is_a_config_error():
    from qnm_hw.core.errors import ConfigError

    with pytest.raises(ConfigError, match="observation"):
        load_config(overrides={"quantum": {"observation": "halves"}})
