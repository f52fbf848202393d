"""Known-answer checks of the baselines' building blocks on small cases."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from qnm_hw.algorithms.base import EnvSpec, Transition
from qnm_hw.algorithms.maddpg import MADDPGConfig, gumbel_noise, gumbel_softmax_st
from qnm_hw.algorithms.mappo import gae, ppo_clip_loss
from qnm_hw.algorithms.networks import MLP, agent_inputs, dense_macs
from qnm_hw.algorithms.qmix import QMixer
from qnm_hw.algorithms.registry import load_algorithm
from qnm_hw.algorithms.vdn import SumMixer
from qnm_hw.core.config import load_config
from qnm_hw.env.layout import OBS_DIM
from qnm_hw.hardware.neuromorphic.energy import dense_energy_j
from qnm_hw.runs.driver import env_spec, make_env

AGENTS = tuple(f"uav_{i}" for i in range(10))


# -- QMIX / VDN mixing ---------------------------------------------------------------------------
@pytest.mark.parametrize("seed", range(5))
def test_qmix_mixing_is_monotonic_in_every_agent_q(seed):
    torch.manual_seed(seed)
    mixer = QMixer(n_agents=4, state_dim=11, embed=8, hypernet_embed=16)
    for p in mixer.parameters():  # large random weights of both signs
        torch.nn.init.normal_(p, std=2.0)
    qs = torch.randn(256, 4, requires_grad=True) * 5
    qs.retain_grad()
    states = torch.randn(256, 11) * 3
    q_tot = mixer(qs, states)
    (grad,) = torch.autograd.grad(q_tot.sum(), qs)
    assert grad.shape == (256, 4)
    assert (grad >= 0).all()
    assert (grad > 0).any()  # and it does depend on the agents


def test_qmix_depends_on_the_state():
    torch.manual_seed(0)
    mixer = QMixer(3, 5)
    qs = torch.randn(8, 3)
    a, b = mixer(qs, torch.zeros(8, 5)), mixer(qs, torch.ones(8, 5))
    assert not torch.allclose(a, b)


def test_vdn_mixer_is_the_sum_of_agent_qs():
    qs = torch.randn(64, 5)
    out = SumMixer()(qs, torch.randn(64, 7))
    torch.testing.assert_close(out, qs.sum(dim=1))
    (grad,) = torch.autograd.grad(SumMixer()(qs.requires_grad_(), None).sum(), qs)
    torch.testing.assert_close(grad, torch.ones_like(qs))


# -- PPO clip ------------------------------------------------------------------------------------
def _clip_grad(ratio: float, adv: float, clip: float = 0.2) -> float:
    logp_old = torch.tensor([0.0])
    logp_new = torch.tensor([float(np.log(ratio))], requires_grad=True)
    loss = ppo_clip_loss(logp_new, logp_old, torch.tensor([adv]), clip)
    (g,) = torch.autograd.grad(loss, logp_new)
    return float(g)


def test_ppo_clip_gradient_is_zero_outside_the_trust_region_in_the_favoured_direction():
    # positive advantage: pushing the ratio above 1 + eps gains nothing more
    assert _clip_grad(1.5, +1.0) == 0.0
    # negative advantage: pushing the ratio below 1 - eps gains nothing more
    assert _clip_grad(0.5, -1.0) == 0.0
    # inside the region the gradient is the plain policy gradient, -ratio * A
    assert _clip_grad(1.1, +2.0) == pytest.approx(-1.1 * 2.0)
    assert _clip_grad(0.9, -2.0) == pytest.approx(0.9 * 2.0)
    # outside, in the unfavoured direction, the unclipped term is the minimum: still a gradient
    assert _clip_grad(0.5, +1.0) == pytest.approx(-0.5)
    assert _clip_grad(1.5, -1.0) == pytest.approx(1.5)


def test_ppo_clip_loss_value():
    loss = ppo_clip_loss(
        torch.log(torch.tensor([2.0, 0.5])), torch.zeros(2), torch.tensor([1.0, -1.0]), 0.2
    )
    # min(2*1, 1.2*1) = 1.2 and min(0.5*-1, 0.8*-1) = -0.8 -> -(1.2 - 0.8) / 2
    assert float(loss) == pytest.approx(-0.2)


def test_gae_known_answer():
    # one agent, 3 steps, no termination: hand computation
    r = np.array([[1.0], [0.0], [2.0]])
    v = np.array([[0.5], [1.0], [0.0], [3.0]])
    g, lam = 0.9, 0.8
    d = [1 + g * 1.0 - 0.5, 0 + g * 0.0 - 1.0, 2 + g * 3.0 - 0.0]
    a2 = d[2]
    a1 = d[1] + g * lam * a2
    a0 = d[0] + g * lam * a1
    np.testing.assert_allclose(gae(r, v, np.zeros((3, 1)), g, lam)[:, 0], [a0, a1, a2])
    # a crash at step 1 stops the bootstrap and the trace there
    adv = gae(r, v, np.array([[0.0], [1.0], [0.0]]), g, lam)[:, 0]
    assert adv[1] == pytest.approx(0.0 - 1.0)


# -- Gumbel-softmax straight-through -------------------------------------------------------------
def test_gumbel_softmax_st_forward_one_hot_backward_soft():
    rng = np.random.default_rng(0)
    logits = torch.randn(32, 9, requires_grad=True)
    noise = gumbel_noise(rng, (32, 9))
    w = torch.randn(32, 9)
    y = gumbel_softmax_st(logits, noise, temperature=0.7)
    # forward: exactly one-hot at argmax(logits + noise)
    assert torch.equal(y.detach().sum(-1), torch.ones(32))
    assert torch.equal(y.detach().argmax(-1), (logits + noise).argmax(-1))
    assert set(torch.unique(y.detach()).tolist()) <= {0.0, 1.0}
    # backward: the gradient of the soft sample
    (g_st,) = torch.autograd.grad((w * y).sum(), logits)
    soft = torch.softmax((logits + noise) / 0.7, -1)
    (g_soft,) = torch.autograd.grad((w * soft).sum(), logits)
    torch.testing.assert_close(g_st, g_soft)
    assert g_st.abs().sum() > 0


def test_gumbel_argmax_samples_the_softmax_distribution():
    rng = np.random.default_rng(1)
    logits = torch.tensor([1.0, 0.0, -1.0, 2.0])
    idx = (logits + gumbel_noise(rng, (40000, 4))).argmax(-1)
    freq = np.bincount(idx.numpy(), minlength=4) / 40000
    np.testing.assert_allclose(freq, torch.softmax(logits, 0).numpy(), atol=0.01)


# -- shared pieces -------------------------------------------------------------------------------
def test_agent_inputs_append_one_hot_ids():
    obs = np.arange(12, dtype=np.float32).reshape(3, 4)
    x = agent_inputs(obs, 3)
    assert x.shape == (3, 7)
    torch.testing.assert_close(x[:, 4:], torch.eye(3))
    xb = agent_inputs(np.zeros((5, 3, 4)), 3)
    assert xb.shape == (5, 3, 7)
    torch.testing.assert_close(xb[2, :, 4:], torch.eye(3))


def test_dense_energy_counts_every_mac_of_the_mlp():
    mlp = MLP(43, 9, (64, 64))
    assert dense_macs(mlp) == 43 * 64 + 64 * 64 + 64 * 9
    assert dense_energy_j(1000) == pytest.approx(1000 * (3.7 + 0.9 + 5.0) * 1e-12)


def test_maddpg_updates_at_its_sources_cadence_and_batch(tiny_config, tmp_path):
    """Lowe et al.'s code: one update of a 1024-step minibatch every 100 environment steps."""
    assert (MADDPGConfig().batch_size, MADDPGConfig().update_every) == (1024, 100)
    tables = {"maddpg": {"batch_size": 4, "update_every": 3}}
    cfg = tiny_config("maddpg", 1, out=str(tmp_path / "m"), algorithms=tables)
    env = make_env(cfg)
    algo = load_algorithm("maddpg")(cfg, env_spec(env))
    try:
        n, spec = algo.n, algo.spec
        obs = np.zeros((n, spec.obs_dim), np.float32)
        sampled = []
        real_sample = algo.replay.sample
        algo.replay.sample = lambda rng, size: sampled.append(size) or real_sample(rng, size)
        tr = Transition(
            obs=obs, state=np.zeros(spec.state_dim, np.float32), actions=np.zeros(n, np.int64),
            rewards=np.zeros(n), costs=np.zeros(n), next_obs=obs,
            next_state=np.zeros(spec.state_dim, np.float32), terminated=np.zeros(n, bool),
            truncated=np.zeros(n, bool), alive=np.ones(n, bool),
        )  # fmt: skip
        logged = [bool(algo.observe(tr)) for _ in range(11)]
        # Steps 3, 6, 9 are update steps; at step 3 the replay holds 3 < 4 rows: no update yet.
        assert logged == [False] * 5 + [True] + [False] * 2 + [True] + [False] * 2
        assert algo.n_updates == 2 and sampled == [4, 4] and algo.n_steps == 11
    finally:
        algo.close()
        env.close()


def test_qmix_and_vdn_literal_schedules_are_pymarls(tiny_config, tmp_path):
    """``schedule = "literal"``: a copy every 200 episodes, epsilon over 50,000 steps."""
    tables = {"qmix": {"schedule": "literal"}}
    cfg = tiny_config("qmix", 1, out=str(tmp_path / "q"), algorithms=tables)
    env = make_env(cfg)
    qmix = load_algorithm("qmix")(cfg, env_spec(env))
    try:
        assert (qmix.hp.target_update_unit, qmix.target_interval) == ("episodes", 200)
        qmix.n_steps = 25_000
        assert qmix.epsilon == pytest.approx(1.0 - 0.95 * 0.5)
        qmix.n_steps = 60_000
        assert qmix.epsilon == pytest.approx(0.05)
        _bump(qmix.agent)  # the online network moves; the target keeps the old weights
        target = [p.clone() for p in qmix.target_agent.parameters()]
        for _ in range(199):
            qmix.end_episode({})
        assert _same(target, qmix.target_agent.parameters())
        qmix.end_episode({})  # the 200th episode: copy
        assert _same(qmix.agent.parameters(), qmix.target_agent.parameters())
    finally:
        qmix.close()
        env.close()


PAPER_SPEC = EnvSpec(n_agents=10, obs_dim=OBS_DIM, state_dim=90, n_actions=9, agents=AGENTS)


@pytest.mark.parametrize("algo", ["qmix", "vdn"])
def test_the_default_schedule_is_pymarls_scaled_to_the_paper_presets_budget(algo):
    """10,000 steps: epsilon over 2.4% of them (244), a copy every episode (the floor)."""
    scaled = load_algorithm(algo)(load_config("paper", overrides={"algo": algo}), PAPER_SPEC)
    literal = load_algorithm(algo)(
        load_config(
            "paper", overrides={"algo": algo, "algorithms": {algo: {"schedule": "literal"}}}
        ),
        PAPER_SPEC,
    )
    try:
        assert scaled.hp.schedule == "budget" and scaled.total_steps == 10_000
        assert (scaled.epsilon_span, scaled.target_interval) == (244, 1)
        assert round(10_000 * 50_000 / 2_050_000) == 244  # PyMARL's share, as the docstring says
        scaled.n_steps = 122
        assert scaled.epsilon == pytest.approx(1.0 - 0.95 * 122 / 244)
        # The literal values at this budget: no copy within the run, epsilon 0.81 at its end.
        assert (literal.epsilon_span, literal.target_interval) == (50_000, 200)
        literal.n_steps = 10_000
        assert literal.epsilon == pytest.approx(0.81)
    finally:
        scaled.close()
        literal.close()


def test_the_budget_schedule_scales_with_the_run_and_keeps_its_floor(tiny_config, tmp_path):
    """2,000 episodes of 30 steps: a copy every 12 episodes; the updates unit floors at one
    episode's updates; epsilon_anneal_steps = 0 still anneals over the run."""
    big = tiny_config("vdn", 2000, out=str(tmp_path / "b"))
    tables = {"vdn": {"target_update_unit": "updates", "epsilon_anneal_steps": 0}}
    small = tiny_config("vdn", 20, out=str(tmp_path / "s"), algorithms=tables)
    env = make_env(big)
    spec = env_spec(env)
    a, b = load_algorithm("vdn")(big, spec), load_algorithm("vdn")(small, spec)
    try:
        share = 200 * 60 / 2_050_000
        assert a.target_interval == round(share * 2000) == 12
        assert a.epsilon_span == round(2000 * 30 * 50_000 / 2_050_000) == 1463
        assert b.target_interval == 30 and b.epsilon_span == b.total_steps == 600
        _bump(a.agent)
        before = [p.clone() for p in a.target_agent.parameters()]
        for _ in range(11):
            a.end_episode({})
        assert _same(before, a.target_agent.parameters())
        a.end_episode({})  # the 12th episode: copy
        assert _same(a.agent.parameters(), a.target_agent.parameters())
    finally:
        a.close()
        b.close()
        env.close()


def _bump(net: torch.nn.Module) -> None:
    with torch.no_grad():
        for p in net.parameters():
            p.add_(1.0)


def test_the_update_unit_and_the_run_long_epsilon_remain_settings(tiny_config, tmp_path):
    tables = {"vdn": {"target_update_unit": "updates", "epsilon_anneal_steps": 0}}
    tables["vdn"]["schedule"] = "literal"
    cfg = tiny_config("vdn", 10, out=str(tmp_path / "v"), algorithms=tables)
    env = make_env(cfg)
    vdn = load_algorithm("vdn")(cfg, env_spec(env))
    try:
        vdn.n_steps = vdn.total_steps // 2
        assert vdn.epsilon == pytest.approx(1.0 - 0.95 * 0.5, abs=0.01)
        with torch.no_grad():
            for p in vdn.agent.parameters():
                p.add_(1.0)
        before = [p.clone() for p in vdn.target_agent.parameters()]
        for _ in range(300):
            vdn.end_episode({})  # episodes no longer copy the target
        assert _same(before, vdn.target_agent.parameters())
    finally:
        vdn.close()
        env.close()


def _same(a, b) -> bool:
    return all(torch.equal(x, y) for x, y in zip(list(a), list(b), strict=True))
