"""Spiking DQN: learns a contextual bandit; checkpoints round-trip through safetensors/JSON/npz."""

import numpy as np
import pytest
import torch

from qnm_hw.core.checkpoint import Checkpoint
from qnm_hw.core.errors import FileFormatError, ValidationError
from qnm_hw.hardware.neuromorphic import load_backend
from qnm_hw.runs.directory import RunDirectory
from qnm_hw.spiking.learner import DQNConfig, ReplayBuffer, SpikingDQN


def bandit(rng, n):
    """Context c in {0, 1, 2} as one-hot (plus noise); reward 1 for action c, else 0."""
    c = rng.integers(0, 3, n)
    x = np.eye(3, dtype=np.float32)[c] + rng.normal(0, 0.05, (n, 3)).astype(np.float32)
    return x, c


def test_learns_contextual_bandit():
    torch.manual_seed(0)
    cfg = DQNConfig(n_in=3, n_out=3, n_hidden=32, eps_decay_steps=2000, target_every=50, seed=0)
    agent = SpikingDQN(cfg)
    rng = np.random.default_rng(0)
    x_eval, c_eval = bandit(np.random.default_rng(99), 300)
    before = np.mean(agent.act(x_eval, explore=False) == c_eval)
    losses = []
    for _ in range(250):
        x, c = bandit(rng, 8)
        a = agent.act(x)
        agent.observe(x, a, (a == c).astype(np.float32), x, np.ones(8))
        out = agent.update()
        if out:
            losses.append(out["td_loss"])
            assert set(out) == {
                "loss",
                "td_loss",
                "energy",
                "margin_loss",
                "count_margin_loss",
                "q_mean",
            }
    after = np.mean(agent.act(x_eval, explore=False) == c_eval)
    assert after >= 0.8, (before, after)  # chance is 1/3
    assert np.mean(losses[-30:]) < np.mean(losses[:30])
    assert agent.epsilon < 0.2
    # The trained weights run on the Nengo reference unchanged.
    spec = agent.to_spec()
    with load_backend("nengo-cpu").build(spec, 300) as r:
        np.testing.assert_array_equal(r.decide(x_eval).actions, agent.act(x_eval, explore=False))


def test_checkpoint_round_trip(tmp_path):
    cfg = DQNConfig(n_in=41, n_hidden=16, seed=3)
    agent = SpikingDQN(cfg)
    assert agent.q.has_guard  # inputs start with the observation: guard attached
    rng = np.random.default_rng(1)
    for _ in range(5):
        x = rng.uniform(0, 0.5, (8, 41)).astype(np.float32)
        agent.observe(x, agent.act(x), rng.normal(size=8), x, np.zeros(8))
        agent.update()
    # Through the run directory, as the hybrid checkpoints it: safetensors, npz, JSON.
    tensors, meta = agent.state_dict()
    rd = RunDirectory(tmp_path / "run")
    ckpt = Checkpoint(tensors=tensors, arrays=agent.buffer.to_arrays(), state={"dqn": meta})
    with rd.locked():
        rd.save_checkpoint("ep-000001", ckpt)
        back = rd.load_checkpoint("ep-000001")
    loaded = SpikingDQN(cfg)
    loaded.load_state_dict(back.tensors, back.state["dqn"])
    loaded.buffer = ReplayBuffer.from_arrays(back.arrays)
    x = rng.uniform(0, 0.5, (8, 41)).astype(np.float32)
    np.testing.assert_array_equal(agent.q_values(x), loaded.q_values(x))
    assert loaded.n_updates == agent.n_updates and loaded.buffer.size == agent.buffer.size
    np.testing.assert_array_equal(loaded.buffer.obs[:40], agent.buffer.obs[:40])
    # Same RNG state: the same exploration and the same next update.
    np.testing.assert_array_equal(agent.act(x), loaded.act(x))
    a, b = agent.update(), loaded.update()
    assert a == pytest.approx(b)


def test_bad_inputs_and_files(tmp_path):
    agent = SpikingDQN(DQNConfig(n_in=4, n_out=3, n_hidden=8))
    with pytest.raises(ValidationError, match="shape"):
        agent.act(np.zeros((2, 5), np.float32))
    with pytest.raises(ValidationError, match="NaN"):
        agent.act(np.full((2, 4), np.nan, np.float32))
    with pytest.raises(ValidationError, match="actions"):
        agent.observe(np.zeros((1, 4)), [7], [0.0], np.zeros((1, 4)), [0])
    tensors, meta = agent.state_dict()
    with pytest.raises(FileFormatError, match="format_version"):
        agent.load_state_dict(tensors, {**meta, "format_version": 99})
    other = SpikingDQN(DQNConfig(n_in=5, n_out=3, n_hidden=8))
    with pytest.raises(FileFormatError, match="does not fit"):
        other.load_state_dict(tensors, meta)


def test_dueling_learner_keeps_the_advantage_scale_and_learns_the_value_scale():
    rng = np.random.default_rng(0)
    c = DQNConfig(n_in=6, n_hidden=16, steps=20, batch_size=16, population=2, dueling=True)
    dqn = SpikingDQN(c)
    assert dqn.to_spec().value_group and dqn.to_spec().n_actions == c.n_out
    x = rng.uniform(-1, 1, (64, 6)).astype(np.float32)
    # A constant large reward: the state value rises, the advantages need not move.
    dqn.observe(x, rng.integers(0, c.n_out, 64), np.full(64, 5.0), x, np.ones(64))
    before = dqn.to_spec().value_scale
    for _ in range(30):
        dqn.update()
    spec = dqn.to_spec()
    assert spec.decode_scale == pytest.approx(c.advantage_scale)
    assert spec.value_scale != pytest.approx(before)
    q = dqn.q_values(x)
    with load_backend("torch-lif").build(spec, 64) as r:  # the runner decodes the same Q
        np.testing.assert_allclose(r.decide(x).q_values, q, rtol=1e-5, atol=1e-5)


def test_count_margin_loss_is_the_hinge_on_the_greedy_actions_spike_lead():
    dqn = SpikingDQN(DQNConfig(n_in=4, n_out=3, n_hidden=8, population=2, count_margin=3.0))
    # Per-action counts (pairs summed): 3,0,2 (lead 1: 2 short), 0,7,0 (lead 7), 2,2,0 (a tie,
    # the lower index greedy: 2 short, a 2-spike winner asks no more than silence), 1,0,0.
    out = torch.tensor(
        [[2, 1, 0, 0, 1, 1], [0, 0, 4, 3, 0, 0], [1, 1, 2, 0, 0, 0], [1, 0, 0, 0, 0, 0]],
        dtype=torch.float64,
        requires_grad=True,
    )
    q = dqn.q.action_counts(out.detach())  # the greedy action: argmax, the lower index on a tie
    loss = dqn.count_margin_loss(out, q)
    assert float(loss.detach()) == pytest.approx((2 + 0 + 2 + 0) / 4)
    loss.backward()
    grad = out.grad[:, ::2]  # d loss / d action count: that of each neuron of its group
    # Only the runner-up of a thin decision is pushed down; the greedy action is left alone.
    np.testing.assert_allclose(grad.numpy(), [[0, 0, 0.25], [0, 0, 0], [0, 0.25, 0], [0, 0, 0]])


def _margins_after_training(count_margin: float) -> tuple[float, float]:
    """Mean greedy spike lead and accuracy on a held-out bandit after 150 updates."""
    cfg = DQNConfig(
        n_in=3, n_out=3, n_hidden=32, population=4, dueling=True, eps_decay_steps=600,
        target_every=50, seed=0, count_margin=count_margin, count_margin_weight=0.1,
    )  # fmt: skip
    agent = SpikingDQN(cfg)
    rng = np.random.default_rng(0)
    for _ in range(150):
        x, c = bandit(rng, 8)
        a = agent.act(x)
        agent.observe(x, a, (a == c).astype(np.float32), x, np.ones(8))
        agent.update()
    x_eval, c_eval = bandit(np.random.default_rng(99), 300)
    with torch.no_grad():
        q, r = agent.q(torch.from_numpy(x_eval), surrogate=False)
    counts = np.sort(agent.q.action_counts(r.out_counts).numpy(), axis=1)
    accuracy = np.mean(q.numpy().argmax(axis=1) == c_eval)
    return float(np.mean(counts[:, -1] - counts[:, -2])), float(accuracy)


def test_count_margin_widens_the_decisions_spike_margins_and_keeps_the_policy():
    lead_off, acc_off = _margins_after_training(0.0)
    lead_on, acc_on = _margins_after_training(4.0)
    assert lead_on > lead_off + 0.5, (lead_off, lead_on)  # measured 4.96 -> 6.00
    assert acc_on >= 0.9 and acc_off >= 0.9, (acc_off, acc_on)  # chance is 1/3
