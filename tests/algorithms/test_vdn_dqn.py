"""VDN+DQN is VDN+SNN with a dense agent network: same inputs, width, readout and settings."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from qnm_hw.algorithms.base import DifferentiablePolicy, scored
from qnm_hw.algorithms.networks import dense_macs
from qnm_hw.algorithms.vdn_dqn import VDNDQN, DenseQNetwork
from qnm_hw.algorithms.vdn_snn import VDNSNN
from qnm_hw.hardware.neuromorphic.energy import dense_energy_j
from qnm_hw.hardware.neuromorphic.spec import NetworkSpec
from qnm_hw.runs.driver import env_spec, make_env, run_episode
from qnm_hw.spiking.learner import SpikingQNetwork
from qnm_hw.spiking.readout import PopulationReadout, readout_settings


@pytest.fixture
def twins(tiny_config):
    """``make(**neuro) -> (vdn-snn, vdn-dqn, env)`` on the tiny forest, demo's [neuro]."""
    made = []

    def make(**neuro):
        snn_cfg = tiny_config("vdn-snn", 2, neuro={"backend": "torch-lif", **neuro})
        dqn_cfg = snn_cfg.model_copy(update={"algo": "vdn-dqn"})
        env = make_env(snn_cfg)
        pair = VDNSNN(snn_cfg, env_spec(env)), VDNDQN(dqn_cfg, env_spec(env))
        made.append((pair, env))
        return (*pair, env)

    yield make
    for (snn, dqn), env in made:
        snn.close()
        dqn.close()
        env.close()


@pytest.mark.parametrize(
    ("neuro", "groups", "units"),
    [({}, 10, 80), ({"population": 1, "dueling": False}, 9, 9)],
)
def test_the_twin_has_the_spiking_networks_inputs_width_and_readout(twins, neuro, groups, units):
    snn, dqn, _ = twins(**neuro)
    spec, net = snn.agent.spec, dqn.agent
    assert isinstance(net, DenseQNetwork) and not isinstance(net, SpikingQNetwork)
    assert net.hidden.in_features == spec.n_in == snn.n_in == dqn.n_in
    assert net.hidden.out_features == spec.n_hidden == 128  # [neuro] n_hidden of the preset
    assert net.n_units == net.out.out_features == spec.n_out == units
    assert (net.n_actions, net.population, net.value_group) == (
        spec.n_actions,
        spec.population,
        spec.value_group,
    )
    assert net.group_counts(torch.zeros(3, units)).shape == (3, groups)
    # the same initial decode: Q per unit of group output, offset, value scale
    assert net.readout_values() == snn.agent.readout_values()
    # and the same trained decode parameters (the dense layers' are those of its submodules)
    trained = {"offset", "log_value_scale" if spec.value_group else "log_scale"}
    assert {n for n, _ in net.named_parameters() if "." not in n} == trained
    assert trained <= {n for n, _ in snn.agent.named_parameters()}


def test_the_twin_resolves_the_same_training_settings(twins):
    snn, dqn, _ = twins()
    settings = snn.hp.model_dump()
    assert settings.pop("guard") is False and "guard" not in dqn.hp.model_dump()
    assert dqn.hp.model_dump() == settings
    assert settings["lr"] == 1e-3 and settings["target_update_every"] == 200
    assert settings["double_q"] is False and settings["buffer_size"] == 50_000
    assert (dqn.epsilon_span, dqn.target_interval) == (snn.epsilon_span, snn.target_interval)
    assert dqn.epsilon_span == dqn.total_steps  # epsilon over the run
    for algo in (snn, dqn):
        assert type(algo.opt) is torch.optim.Adam and algo.opt.defaults["lr"] == 1e-3
        assert algo.replay.capacity == 50_000
    # the network's seed is the same draw: exploration and replay use the same stream
    assert dqn.rng.bit_generator.state == snn.rng.bit_generator.state


def test_one_readout_decodes_both_networks():
    assert DenseQNetwork.decode is SpikingQNetwork.decode is PopulationReadout.decode
    # known answer: population 2, 3 actions and the value group; groups (3, 7, 11 | 15)
    out = torch.tensor([[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0]])
    net = DenseQNetwork(4, 5, 3, readout_settings(2, True, 0.1))
    q = net.decode(out).detach().numpy()
    np.testing.assert_allclose(q, [[15 - 0.4, 15.0, 15 + 0.4]], rtol=1e-6)
    spec = NetworkSpec.random(4, 5, 3, population=2, value_group=True, decode_scale=0.1)
    np.testing.assert_allclose(q, spec.decode(out.numpy()), rtol=1e-6)
    plain = DenseQNetwork(4, 5, 3, readout_settings(2, False, 0.1))
    np.testing.assert_allclose(plain.decode(out[:, :6]).detach().numpy(), [[3.0, 7.0, 11.0]])


def test_it_is_attacked_through_autograd_and_acts_greedily_on_those_scores(twins):
    _, dqn, env = twins()
    env.reset(seed=0)
    obs = env.observe_all().astype(np.float32)
    assert scored(dqn) is dqn and isinstance(dqn, DifferentiablePolicy) and dqn.has_gradients
    x = torch.from_numpy(obs).requires_grad_(True)
    scores = dqn.action_scores(x)
    assert scores.shape == (dqn.n, 9)
    scores.max(dim=1).values.sum().backward()
    assert torch.isfinite(x.grad).all() and x.grad.abs().sum() > 0
    res = dqn.act(obs, explore=False)
    np.testing.assert_array_equal(res.actions, scores.detach().numpy().argmax(axis=1))


def test_no_backend_no_spike_term_and_the_dense_energy_gauge(twins):
    snn, dqn, env = twins()
    assert VDNDQN.backend_kinds == () and dqn.backends() == {}
    assert dqn.extra_loss() == 0.0
    macs = dqn.n_in * 128 + 128 * 80
    assert dense_macs(dqn.agent) == macs
    res = run_episode(env, dqn, seed=1, episode=0, explore=True, learn=True)
    assert res.metrics["energy_per_decision_j"] == pytest.approx(dense_energy_j(macs))
    assert "spike_entropy" not in res.metrics or not np.isfinite(res.metrics["spike_entropy"])


def test_training_moves_the_trained_decode_and_keeps_the_advantage_scale(twins):
    _, dqn, env = twins()
    net = dqn.agent
    before = {n: t.detach().clone() for n, t in net.state_dict().items()}
    for episode in range(2):  # the first fills the replay to a batch
        run_episode(env, dqn, seed=1, episode=episode, explore=True, learn=True)
    assert dqn.n_updates > 0
    after = net.state_dict()
    for name in ("hidden.weight", "out.weight", "offset", "log_value_scale"):
        assert not torch.equal(before[name], after[name]), name
    assert torch.equal(before["log_scale"], after["log_scale"])  # the fixed advantage scale
