"""``ALGO+shield`` (qnm_hw.algorithms.shielded): the shield any algorithm wears, and what it learns.

Known answers on constructed observations (a move into an adjacent obstacle is vetoed, the
learner gets the executed step and the penalised proposal), the real learners' use of the
proposal (replay rows, MAPPO's PPO rows), and a CLI run whose records say it was shielded.
"""

from __future__ import annotations

import csv

import numpy as np
import pytest

from qnm_hw.algorithms.base import ActResult, Algorithm, EnvSpec, Transition
from qnm_hw.algorithms.registry import is_algorithm_name, load_algorithm
from qnm_hw.algorithms.shielded import Shielded, shielded_class
from qnm_hw.core.config import load_config
from qnm_hw.core.errors import ConfigError
from qnm_hw.env.layout import DIRECTION_ACTIONS, N_ACTIONS, OBS_DIM, OBS_LAYOUT
from qnm_hw.evaluation.compare.runner import parse_algos
from qnm_hw.runs.driver import env_spec, make_env, preflight
from qnm_hw.safety.shield import EVADE, unsafe_actions

X_POS = DIRECTION_ACTIONS[0]
SPEC = EnvSpec(n_agents=2, obs_dim=OBS_DIM, state_dim=3, n_actions=N_ACTIONS, agents=("a", "b"))


def _obs() -> np.ndarray:
    """Two agents at rest; agent 0 has an obstacle in the adjacent cell along x+."""
    obs = np.zeros((2, OBS_DIM), dtype=np.float32)
    obs[:, OBS_LAYOUT["energy"]] = 1.0
    obs[0, OBS_LAYOUT["obstacle_proximity"].start] = 0.75  # 1 - 1/(3+1): one cell away
    return obs


class AlwaysXPlus(Algorithm):
    """Proposes x+ for every agent, prefers y+ next; records what it is told."""

    name = "always-x"

    def __init__(self, config, spec):
        super().__init__(config, spec)
        self.seen: list[tuple[str, Transition, np.ndarray | None]] = []
        self.shielded: list[tuple[np.ndarray, np.ndarray]] = []

    def act(self, obs, *, explore):
        n = len(obs)
        q = np.zeros((n, N_ACTIONS))
        q[:, X_POS], q[:, DIRECTION_ACTIONS[2]] = 2.0, 1.0
        probs = np.full((n, N_ACTIONS), 1.0 / N_ACTIONS)
        return ActResult(np.full(n, X_POS, dtype=np.int64), probs, trace={"q_values": q})

    def on_shielded(self, executed, vetoed):
        self.shielded.append((executed.copy(), vetoed.copy()))

    def observe(self, tr):
        self.seen.append(("executed", tr, None))
        return {"observed": 1.0}

    def observe_vetoed(self, tr, vetoed):
        self.seen.append(("proposal", tr, vetoed.copy()))
        return {"vetoed": float(vetoed.sum())}


def _transition(actions: np.ndarray) -> Transition:
    obs = _obs()
    return Transition(
        obs=obs,
        state=np.zeros(3),
        actions=actions,
        rewards=np.array([1.0, 2.0]),
        costs=np.zeros(2),
        next_obs=obs,
        next_state=np.zeros(3),
        terminated=np.zeros(2, dtype=bool),
        truncated=np.zeros(2, dtype=bool),
        alive=np.ones(2, dtype=bool),
    )


@pytest.fixture
def shielded_stub():
    cfg = load_config("demo", overrides={"safety": {"shield_penalty": 5.0}})
    return shielded_class(AlwaysXPlus)(cfg, SPEC)


def test_the_shield_never_executes_a_vetoed_action(shielded_stub):
    obs = _obs()
    assert unsafe_actions(obs)[0, X_POS] and not unsafe_actions(obs)[1, X_POS]
    res = shielded_stub.act(obs, explore=True)
    # Agent 0's x+ is vetoed and replaced by its best-ranked safe action (y+); agent 1 keeps x+.
    assert res.actions.tolist() == [DIRECTION_ACTIONS[2], X_POS]
    assert not unsafe_actions(obs)[np.arange(2), res.actions].any()
    assert res.action_probs[0].tolist() == np.eye(N_ACTIONS)[DIRECTION_ACTIONS[2]].tolist()
    assert res.counters["shield_interventions"] == 1.0
    assert res.gauges["shielded"] == 1.0 and res.gauges["decided_shield"] == 0.5
    assert res.trace["shield_proposed"].tolist() == [X_POS, X_POS]
    executed, vetoed = shielded_stub.inner.shielded[0]
    assert executed.tolist() == res.actions.tolist() and vetoed.tolist() == [True, False]


def test_the_learner_receives_the_executed_step_then_the_penalised_proposal(shielded_stub):
    res = shielded_stub.act(_obs(), explore=True)
    losses = shielded_stub.observe(_transition(res.actions))
    (k1, executed, _), (k2, proposal, vetoed) = shielded_stub.inner.seen
    assert (k1, k2) == ("executed", "proposal")
    assert executed.actions.tolist() == res.actions.tolist()
    assert executed.rewards.tolist() == [1.0, 2.0]
    assert proposal.actions.tolist() == [X_POS, X_POS]  # the vetoed proposal, the kept action
    assert proposal.rewards.tolist() == [1.0 - 5.0, 2.0]  # the penalty only where vetoed
    assert vetoed.tolist() == [True, False]
    assert losses == {"observed": 1.0, "vetoed": 1.0}


def test_no_veto_no_proposal(shielded_stub):
    obs = _obs()
    obs[0, OBS_LAYOUT["obstacle_proximity"].start] = 0.0
    res = shielded_stub.act(obs, explore=True)
    shielded_stub.observe(_transition(res.actions))
    assert [k for k, _, _ in shielded_stub.inner.seen] == ["executed"]
    assert not shielded_stub.inner.shielded and res.gauges["decided_shield"] == 0.0


class AlwaysEvade(AlwaysXPlus):
    """Proposes evade for every agent (the greedy policy of issue 33's gap), hover next."""

    name = "always-evade"

    def act(self, obs, *, explore):
        n = len(obs)
        q = np.zeros((n, N_ACTIONS))
        q[:, EVADE], q[:, 0] = 2.0, 1.0
        probs = np.full((n, N_ACTIONS), 1.0 / N_ACTIONS)
        return ActResult(np.full(n, EVADE, dtype=np.int64), probs, trace={"q_values": q})


def test_an_evade_that_may_speed_up_into_a_violation_is_vetoed():
    """Agent 0 moves x+ at speed 1 with a UAV in sight: evade may repeat x+ at speed 2 (a
    velocity violation); agent 1 at rest with the same threat evades one cell: allowed."""
    cfg = load_config("demo", overrides={"safety": {"shield_penalty": 5.0}})
    algo = shielded_class(AlwaysEvade)(cfg, SPEC)
    obs = np.zeros((2, OBS_DIM), dtype=np.float32)
    obs[:, OBS_LAYOUT["energy"]] = 1.0
    obs[:, OBS_LAYOUT["agent_proximity"].start + 2] = 0.25  # a UAV 3 cells along y+
    obs[0, OBS_LAYOUT["velocity"].start] = 1 / 3
    res = algo.act(obs, explore=False)
    assert res.actions.tolist() == [0, EVADE]  # agent 0's evade replaced by hover
    assert res.counters["shield_interventions"] == 1.0


def _real(name: str, tiny_config, tmp_path):
    cfg = tiny_config(name, episodes=2, out=str(tmp_path / "run"))
    env = make_env(cfg)
    return load_algorithm(name)(cfg, env_spec(env)), env


@pytest.mark.parametrize("name", ["vdn+shield", "qmix-lag+shield", "maddpg+shield"])
def test_replay_learners_store_the_penalised_proposal_beside_the_executed_step(
    name, tiny_config, tmp_path
):
    algo, env = _real(name, tiny_config, tmp_path)
    try:
        n = algo.spec.n_agents
        obs = np.zeros((n, algo.spec.obs_dim), dtype=np.float32)
        algo._proposed = np.full(n, X_POS)  # as if act() had proposed x+ and agent 0 was vetoed
        algo._vetoed = np.arange(n) == 0
        tr = Transition(
            obs=obs,
            state=np.zeros(algo.spec.state_dim),
            actions=np.zeros(n, dtype=np.int64),  # executed: hover
            rewards=np.ones(n),
            costs=np.zeros(n),
            next_obs=obs,
            next_state=np.zeros(algo.spec.state_dim),
            terminated=np.zeros(n, dtype=bool),
            truncated=np.zeros(n, dtype=bool),
            alive=np.ones(n, dtype=bool),
        )
        algo.observe(tr)
        replay = algo.inner.replay
        assert replay.size == 2  # the executed joint step, then the proposal's
        assert replay.actions[0].tolist() == [0] * n
        assert replay.actions[1].tolist() == [X_POS] + [0] * (n - 1)
        assert replay.rewards[0].tolist() == [1.0] * n
        assert replay.rewards[1].tolist() == [1.0 - 5.0] + [1.0] * (n - 1)
    finally:
        algo.close()
        env.close()


def test_mappo_records_the_executed_log_prob_and_pushes_the_proposal_down(tiny_config, tmp_path):
    algo, env = _real("mappo+shield", tiny_config, tmp_path)
    try:
        mappo = algo.inner
        n = algo.spec.n_agents
        obs = np.zeros((n, algo.spec.obs_dim), dtype=np.float32)
        prox = OBS_LAYOUT["obstacle_proximity"]
        obs[:, prox] = 0.75  # an obstacle adjacent in every direction: every move is unsafe
        algo.begin_episode(obs, explore=True, episode=0)
        vetoes, proposals = 0, []
        for _ in range(20):
            res = algo.act(obs, explore=True)
            probs = mappo._policy(obs)
            assert not np.isin(res.actions, DIRECTION_ACTIONS).any()
            logp_exec = np.log(probs[np.arange(n), res.actions])
            assert np.allclose(mappo._logp, logp_exec)
            algo.observe(_step(obs, res.actions, n, algo.spec.state_dim))
            vetoes += int(algo._vetoed.sum())
            proposals += [(i, int(a)) for i, a in enumerate(algo._proposed) if algo._vetoed[i]]
        assert vetoes > 0
        before = mappo._policy(obs)
        out = algo.end_episode({})
        after = mappo._policy(obs)
        assert out["ppo_vetoed_rows"] == vetoes
        moved = [after[i, a] - before[i, a] for i, a in proposals]
        assert np.mean(moved) < 0  # the penalised proposals became less likely
    finally:
        algo.close()
        env.close()


def _step(obs: np.ndarray, actions: np.ndarray, n: int, state_dim: int) -> Transition:
    return Transition(
        obs=obs,
        state=np.zeros(state_dim),
        actions=actions,
        rewards=np.zeros(n),
        costs=np.zeros(n),
        next_obs=obs,
        next_state=np.zeros(state_dim),
        terminated=np.zeros(n, dtype=bool),
        truncated=np.zeros(n, dtype=bool),
        alive=np.ones(n, dtype=bool),
    )


def test_every_registered_algorithm_has_a_shielded_row_but_the_hybrid():
    assert is_algorithm_name("mappo+shield") and is_algorithm_name("random+shield")
    assert not is_algorithm_name("nope+shield")
    cls = load_algorithm("qmix+shield")
    assert issubclass(cls, Shielded) and cls.name == "qmix+shield" and cls.table() == "qmix"
    assert load_algorithm("qmix+shield") is cls  # one class per learner
    with pytest.raises(ConfigError, match="wears its own shield"):
        load_algorithm("hybrid+shield")
    assert parse_algos("qmix+shield,mappo") == ["qmix+shield", "mappo"]
    with pytest.raises(ConfigError, match="wears its own shield"):
        parse_algos("hybrid+shield")


def test_a_shielded_row_reads_its_learners_table_and_refuses_its_own():
    cfg = load_config(
        "demo", overrides={"algo": "mappo+shield", "algorithms": {"mappo": {"lr": 0.001}}}
    )
    assert load_algorithm("mappo+shield").settings(cfg).lr == 0.001
    bad = load_config(
        "demo", overrides={"algo": "mappo+shield", "algorithms": {"mappo+shield": {"lr": 0.1}}}
    )
    with pytest.raises(ConfigError, match=r"\[algorithms.mappo\]"):
        preflight(bad)


def test_a_shielded_mappo_run_end_to_end_says_it_was_shielded(cli, tmp_path):
    config = tmp_path / "tiny.toml"
    config.write_text(
        "[env]\nsize = [12, 12, 5]\nn_agents = 2\nmax_cycles = 20\n[train]\neval_every = 1\n"
    )
    out = tmp_path / "run"
    r = cli(
        "run", "--preset", "demo", "--config", str(config), "--algo", "mappo+shield",
        "--episodes", "2", "--out", str(out),
    )  # fmt: skip
    assert r.code == 0, r.stderr
    assert 'algo = "mappo+shield"' in (out / "config.toml").read_text()
    for name in ("metrics.csv", "eval.csv"):
        rows = _csv(out / name)
        assert rows and all(float(row["shielded"]) == 1.0 for row in rows), name
    metrics = _csv(out / "metrics.csv")
    assert sum(float(row["shield_interventions"]) for row in metrics) > 0
    with np.load(out / "trace.npz") as trace:
        obs = trace["obs"].reshape(-1, trace["obs"].shape[-1])
        acts = trace["actions"].reshape(-1)
    live = acts >= 0
    assert not unsafe_actions(obs[live])[np.arange(live.sum()), acts[live]].any()


def _csv(path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))
