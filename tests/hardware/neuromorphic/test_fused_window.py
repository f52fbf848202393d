"""The fused training window (:class:`FusedLIFWindow`) equals autograd through the stepped window.

The same spike counts and, bit for bit, the same gradients of every input: weights, biases and
the observation, for plain and stacked networks, with and without the guard and the voltage
floor, in float32 (training) and float64. The reference is the step-by-step window that
autograd records (:func:`run_window_stepped`), which the finite-difference checks of
test_surrogate.py verify.
"""

import numpy as np
import pytest
import torch

from qnm_hw.hardware.neuromorphic import NetworkSpec
from qnm_hw.hardware.neuromorphic import dynamics as dyn
from qnm_hw.hardware.neuromorphic.dynamics import (
    FusedLIFWindow,
    run_window,
    run_window_stepped,
    stack_params,
    surrogate_spike,
    window_params,
)
from qnm_hw.spiking.guard import guard_for
from qnm_hw.spiking.learner import DQNConfig, SpikingDQN, SpikingQNetwork


def _spec(n_in: int, guard: bool, min_voltage: float, seed: int = 3) -> NetworkSpec:
    return NetworkSpec.random(
        n_in,
        24,
        9,
        seed=seed,
        steps=12,
        min_voltage=min_voltage,
        guard=guard_for(n_in, 9) if guard else None,
    )


def _grads(spec, x, dtype, fused: bool, monkeypatch, stacked: int = 0):
    """Counts and gradients of a weighted count loss, through the fused or the stepped window."""
    window = run_window if fused else run_window_stepped
    ps = [window_params(spec, dtype) for _ in range(max(stacked, 1))]
    leaves = []
    for k, p in enumerate(ps):
        p.w_h = (p.w_h * (1 + 0.01 * k)).detach().requires_grad_(True)
        p.bias_h = p.bias_h.detach().requires_grad_(True)
        p.w_o = p.w_o.detach().requires_grad_(True)
        p.bias_o = p.bias_o.detach().requires_grad_(True)
        leaves += [p.w_h, p.bias_h, p.w_o, p.bias_o]
    x = x.detach().clone().requires_grad_(True)
    p = stack_params(ps) if stacked else ps[0]
    xs = x if not stacked else x.expand(stacked, *x.shape)
    with torch.enable_grad():
        r = window(
            p,
            xs,
            steps=spec.steps,
            dt=spec.dt,
            tau_rc=spec.tau_rc,
            tau_ref=spec.tau_ref,
            tau_syn=spec.tau_syn,
            min_voltage=spec.min_voltage,
            spike_fn=surrogate_spike(10.0),
        )
        w = torch.arange(1, r.out_counts.shape[-1] + 1, dtype=dtype)
        loss = (r.out_counts * w).sum() + 0.05 * r.hidden_counts.sum()
        if r.guard_counts is not None:
            loss = loss + 0.1 * r.guard_counts.sum()
        loss.backward()
    return [r.out_counts.detach(), r.hidden_counts.detach()], [t.grad for t in [*leaves, x]]


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("guard", [True, False])
@pytest.mark.parametrize("min_voltage", [0.0, float("-inf")])
@pytest.mark.parametrize("stacked", [0, 3])
def test_fused_window_equals_autograd_bit_for_bit(dtype, guard, min_voltage, stacked, monkeypatch):
    spec = _spec(41, guard, min_voltage)
    x = torch.from_numpy(np.random.default_rng(0).uniform(0, 1, (16, 41))).to(dtype)
    counts_ref, grads_ref = _grads(spec, x, dtype, False, monkeypatch, stacked)
    counts, grads = _grads(spec, x, dtype, True, monkeypatch, stacked)
    for a, b in zip(counts_ref, counts, strict=True):
        assert torch.equal(a, b)
    assert all(g is not None for g in grads)
    for a, b in zip(grads_ref, grads, strict=True):
        assert torch.equal(a, b)
    assert any(g.abs().sum() > 0 for g in grads)  # the window does carry gradient


def test_training_windows_take_the_fused_node_and_others_do_not(monkeypatch):
    taken = []
    real = FusedLIFWindow.apply
    monkeypatch.setattr(FusedLIFWindow, "apply", lambda *a: taken.append(1) or real(*a))
    spec = _spec(41, True, 0.0)
    net = SpikingQNetwork(spec)
    x = torch.rand(4, 41)
    net(x, surrogate=True)
    assert taken == [1]
    with torch.no_grad():
        net(x, surrogate=True)  # no gradient wanted: the stepped window, no saved tensors
    net(x, surrogate=False)  # hard spikes
    assert taken == [1]


def test_spiking_dqn_trains_to_the_same_bits_as_with_autograd(monkeypatch):
    def train(fused: bool) -> dict[str, torch.Tensor]:
        if not fused:
            monkeypatch.setattr(dyn, "run_window", run_window_stepped)
        c = DQNConfig(n_in=45, population=8, dueling=True, batch_size=16, seed=5, steps=10)
        dqn = SpikingDQN(c)
        rng = np.random.default_rng(0)
        for _ in range(4):
            obs = rng.uniform(0, 1, (10, 45)).astype(np.float32)
            dqn.observe(
                obs,
                rng.integers(0, 9, 10),
                rng.standard_normal(10).astype(np.float32),
                rng.uniform(0, 1, (10, 45)).astype(np.float32),
                np.zeros(10, np.float32),
            )
        losses = [dqn.update()["loss"] for _ in range(25)]
        monkeypatch.undo()
        return {"losses": torch.tensor(losses), **dict(dqn.q.state_dict())}

    ref, fused = train(False), train(True)
    assert ref.keys() == fused.keys()
    for k in ref:
        assert torch.equal(ref[k], fused[k]), k
