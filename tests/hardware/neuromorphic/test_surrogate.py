"""Surrogate gradient: the fast-sigmoid derivative and the BPTT chain against finite differences.

What is verified, precisely:
1. ``FastSigmoidSpike.backward`` is ``1 / (1 + alpha |x|)^2``, the exact derivative of the smooth
   stand-in ``x / (1 + alpha |x|)`` (checked by central differences of the stand-in).
2. The BPTT chain through the whole window (synapses, leak, reset masks, both layers, the
   guard) is right: with the smooth stand-in as the spike value the network is differentiable,
   and autograd matches central finite differences of that same forward in float64. The
   refractory timer is detached by design (like the reset), so this check runs with
   tau_ref = 0, where the timer never shortens a step; with tau_ref > 0 the gradient leaves
   out the timer's dependence on the spike time (a known, deliberate approximation).
3. With hard spikes (training mode) one step gives the analytic surrogate gradient.
"""

import numpy as np
import torch

from qnm_hw.hardware.neuromorphic import NetworkSpec
from qnm_hw.hardware.neuromorphic.dynamics import (
    FastSigmoidSpike,
    run_window,
    soft_spike,
    window_params,
)
from qnm_hw.spiking.guard import guard_for

ALPHA = 5.0


def test_surrogate_is_derivative_of_soft_spike():
    x = torch.linspace(-2, 2, 101, dtype=torch.float64).requires_grad_(True)
    FastSigmoidSpike.apply(x, ALPHA).sum().backward()
    h = 1e-6
    soft = soft_spike(ALPHA)
    fd = (soft(x.detach() + h) - soft(x.detach() - h)) / (2 * h)
    mask = x.detach().abs() > 1e-3  # |x| has a kink at 0
    np.testing.assert_allclose(x.grad[mask].numpy(), fd[mask].numpy(), rtol=1e-6)
    np.testing.assert_allclose(x.grad.numpy(), 1 / (1 + ALPHA * x.detach().abs().numpy()) ** 2)
    # Forward is a hard step.
    np.testing.assert_array_equal(
        FastSigmoidSpike.apply(x, ALPHA).detach().numpy(), (x > 0).numpy()
    )


def _loss(p, x, spec, spike_fn):
    r = run_window(
        p,
        x,
        steps=spec.steps,
        dt=spec.dt,
        tau_rc=spec.tau_rc,
        tau_ref=spec.tau_ref,
        tau_syn=spec.tau_syn,
        min_voltage=spec.min_voltage,
        spike_fn=spike_fn,
    )
    w = torch.arange(1, r.out_counts.shape[1] + 1, dtype=x.dtype)
    return (r.out_counts * w).sum() + 0.1 * r.hidden_counts.sum()


def test_bptt_matches_finite_differences():
    spec = NetworkSpec.random(41, 6, 9, seed=3, steps=8, tau_ref=0.0, guard=guard_for(41, 9))
    x = torch.from_numpy(np.random.default_rng(0).uniform(0, 1, (2, 41)))
    p = window_params(spec, torch.float64)
    params = {"w_h": p.w_h, "bias_h": p.bias_h, "w_o": p.w_o, "bias_o": p.bias_o}
    for t in params.values():
        t.requires_grad_(True)
    soft = soft_spike(ALPHA)
    _loss(p, x, spec, soft).backward()
    rng = np.random.default_rng(1)
    checked = 0
    for name, t in params.items():
        flat = t.detach().view(-1)
        for i in rng.choice(flat.numel(), size=min(6, flat.numel()), replace=False):
            h = 1e-6
            with torch.no_grad():
                old = flat[i].item()
                flat[i] = old + h
                up = _loss(p, x, spec, soft).item()
                flat[i] = old - h
                down = _loss(p, x, spec, soft).item()
                flat[i] = old
            fd = (up - down) / (2 * h)
            g = t.grad.view(-1)[i].item()
            assert abs(g - fd) <= 1e-4 * max(1.0, abs(fd)), (name, i, g, fd)
            checked += abs(fd) > 1e-8
    assert checked >= 8  # most probed gradients are non-zero


def test_hard_spike_one_step_analytic():
    # One step, no synaptic input yet: v = J (1 - exp(-dt/tau_rc)) with J = bias; d spike/d bias
    # = surrogate(v - 1) * (1 - exp(-dt/tau_rc)).
    spec = NetworkSpec.random(3, 4, 2, seed=0, steps=1)
    p = window_params(spec, torch.float64)
    p.bias_h = torch.tensor([10.0, 25.0, 30.0, 5.0], dtype=torch.float64, requires_grad=True)
    r = run_window(
        p,
        torch.zeros(1, 3, dtype=torch.float64),
        steps=1,
        dt=spec.dt,
        tau_rc=spec.tau_rc,
        tau_ref=spec.tau_ref,
        tau_syn=spec.tau_syn,
        min_voltage=0.0,
        spike_fn=lambda v: FastSigmoidSpike.apply(v, ALPHA),
    )
    r.hidden_counts.sum().backward()
    k = 1 - np.exp(-spec.dt / spec.tau_rc)
    v = p.bias_h.detach().numpy() * k
    np.testing.assert_array_equal(r.hidden_counts.detach().numpy()[0], (v > 1).astype(float))
    np.testing.assert_allclose(p.bias_h.grad.numpy(), k / (1 + ALPHA * np.abs(v - 1)) ** 2)
