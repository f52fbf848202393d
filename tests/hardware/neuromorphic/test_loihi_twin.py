"""The Loihi twin against nengo-loihi's emulator: integer for integer, and differentiable."""

import numpy as np
import pytest
import torch
from neuro_helpers import observations, teacher

from qnm_hw.core.registry import load_profile
from qnm_hw.env.layout import OBS_LAYOUT
from qnm_hw.hardware.neuromorphic import NetworkSpec
from qnm_hw.hardware.neuromorphic.dynamics import surrogate_spike, window_params
from qnm_hw.hardware.neuromorphic.loihi import LoihiBackend, LoihiOptions
from qnm_hw.hardware.neuromorphic.loihi_twin import LoihiMapping, LoihiTwin, _wrap, quantise_bias
from qnm_hw.spiking import learner
from qnm_hw.spiking.guard import guard_for
from qnm_hw.spiking.learner import SpikingQNetwork, choose_refractory, margin_finetune

N_AGENTS = 6


def _with_offsets(spec: NetworkSpec, seed: int) -> NetworkSpec:
    """Non-zero synaptic offsets c (NIR Affine biases) on top of the spec's biases."""
    rng = np.random.default_rng(seed)
    spec = spec.replace(
        c_hidden=rng.normal(0.0, 0.3, spec.n_hidden).astype(np.float32),
        c_out=rng.normal(0.0, 0.4, spec.n_out).astype(np.float32),
    )
    return spec.with_guard(spec.guard) if spec.guard is not None else spec


def _inputs(rng: np.random.Generator, n: int, n_in: int) -> np.ndarray:
    """Observations, a third of them with an obstacle close enough for the guard to fire."""
    x = observations(rng, n, n_in)
    near = rng.random(n) < 0.35
    sl = OBS_LAYOUT["obstacle_proximity"]
    x[near, sl.start + rng.integers(0, 6, int(near.sum()))] = 0.95
    return x


def _compare(spec: NetworkSpec, x: np.ndarray, **opts) -> dict[str, int]:
    """Spike-count differences (output, hidden, guard) between the emulator and the twin."""
    backend = LoihiBackend(load_profile("loihi-emu"), LoihiOptions(**opts))
    twin = backend.dynamics()
    diffs = {"out": 0, "hidden": 0, "guard": 0, "guard_spikes": 0, "out_spikes": 0}
    with backend.build(spec, N_AGENTS) as runner:
        for i in range(0, len(x), N_AGENTS):
            rows = x[i : i + N_AGENTS]
            emu = runner.decide(rows)
            with torch.no_grad():
                r = twin.window(window_params(spec), torch.from_numpy(rows).double(), spec)
            diffs["out"] += int(np.abs(emu.spike_counts - r.out_counts.numpy()).sum())
            diffs["hidden"] += int(np.abs(emu.hidden_spikes - r.hidden_counts.sum(1).numpy()).sum())
            g = r.guard_counts.sum(1).numpy() if r.guard_counts is not None else 0
            diffs["guard"] += int(np.abs(emu.guard_spikes - g).sum())
            diffs["guard_spikes"] += int(emu.guard_spikes.sum())
            diffs["out_spikes"] += int(emu.spike_counts.sum())
    return diffs


@pytest.mark.parametrize("seed", [1, 2])
def test_twin_equals_emulator_on_random_networks(seed):
    spec = _with_offsets(NetworkSpec.random(41, 48, 9, seed=seed, guard=guard_for(41, 9)), seed)
    d = _compare(spec, _inputs(np.random.default_rng(seed), 4 * N_AGENTS, 41))
    assert d["out_spikes"] > 50 and d["guard_spikes"] > 0  # the comparison exercises both
    assert (d["out"], d["hidden"], d["guard"]) == (0, 0, 0), d


def test_twin_equals_emulator_with_a_refractory_period_a_step_shorter():
    """The port's other refractory choice (1 ms: delay 2) runs on the emulator as on the twin."""
    spec = _with_offsets(NetworkSpec.random(41, 48, 9, seed=2, guard=guard_for(41, 9)), 2)
    assert LoihiTwin(LoihiMapping()).refractory_choices(spec) == (0.002, 0.001)
    fast = spec.replace(tau_ref=0.001).with_guard(spec.guard)
    d = _compare(fast, _inputs(np.random.default_rng(2), 4 * N_AGENTS, 41))
    assert d["out_spikes"] > 50 and d["guard_spikes"] > 0
    assert (d["out"], d["hidden"], d["guard"]) == (0, 0, 0), d


def test_port_chooses_the_refractory_period_that_keeps_the_decisions():
    """Decisions the chip makes at 1 ms: from a 2 ms spec the choice finds 1 ms again."""
    spec = _with_offsets(NetworkSpec.random(41, 48, 9, seed=1, guard=guard_for(41, 9)), 1)
    twin = LoihiTwin(LoihiMapping())
    x = _inputs(np.random.default_rng(1), 200, 41)
    fast = spec.replace(tau_ref=0.001).with_guard(spec.guard)
    with torch.no_grad():
        q, _ = SpikingQNetwork(fast, dynamics=twin)(torch.from_numpy(x), surrogate=False)
    chosen, scores = choose_refractory(spec, x, q.numpy().argmax(1), twin)
    assert chosen.tau_ref == 0.001 and scores[0.001] == 1.0 and scores[0.002] < 0.9
    # Its guard is re-sized for the faster maximum rate, as the learner sizes it.
    np.testing.assert_array_equal(chosen.guard.w_out, fast.guard.w_out)
    # Dynamics that execute the refractory period as stated offer no other choice.
    assert SpikingQNetwork(spec).dynamics.refractory_choices(spec) == (spec.tau_ref,)


@pytest.mark.parametrize("dynamics", [None, LoihiTwin(LoihiMapping())], ids=["nengo", "loihi"])
def test_greedy_agreement_in_chunks_judges_every_row_as_one_call(dynamics):
    spec = _with_offsets(NetworkSpec.random(41, 48, 9, seed=3, guard=guard_for(41, 9)), 3)
    net = SpikingQNetwork(spec, dynamics=dynamics)
    x = _inputs(np.random.default_rng(3), 2 * learner.AGREEMENT_CHUNK_ROWS + 17, 41)
    with torch.no_grad():
        q, _ = net(torch.from_numpy(x), surrogate=False)  # one call over every row
    labels = q.numpy().argmax(1)
    assert learner.greedy_agreement(net, x, labels) == 1.0
    flipped = labels.copy()
    flipped[-1] = (labels[-1] + 1) % 9  # the last, partial chunk is judged too
    assert learner.greedy_agreement(net, x, flipped) == 1.0 - 1.0 / len(x)


def test_twin_equals_emulator_without_guard_and_with_options():
    """Fixed fan-out, scale factors, voltage floor off: still integer for integer."""
    spec = _with_offsets(NetworkSpec.random(12, 32, 5, seed=3, min_voltage=-np.inf), 3)
    x = np.random.default_rng(3).uniform(-1, 1, (3 * N_AGENTS, 12)).astype(np.float32)
    d = _compare(spec, x, scale_factors={"hidden": 0.6})
    assert d["out_spikes"] > 20
    assert (d["out"], d["hidden"]) == (0, 0), d


def test_twin_equals_emulator_on_a_trained_network():
    """A network fine-tuned through the twin itself (its weights are no longer random)."""
    rng = np.random.default_rng(5)
    train = _inputs(rng, 160, 41)
    mapping = LoihiMapping()
    spec = margin_finetune(
        _with_offsets(NetworkSpec.random(41, 48, 9, seed=4, guard=guard_for(41, 9)), 4),
        train,
        teacher(train),
        iters=12,
        batch=32,
        dynamics=LoihiTwin(mapping),
    )
    assert spec.dynamics == "loihi"
    d = _compare(spec, _inputs(rng, 4 * N_AGENTS, 41))
    assert d["out_spikes"] > 50
    assert (d["out"], d["hidden"], d["guard"]) == (0, 0, 0), d


def test_integer_helpers_match_nengo_loihi():
    from nengo_loihi.builder.discretize import bias_to_manexp, overflow_signed

    v = np.array([0, 1, -7, 4095, 4096, -8191, 123457, -(2**19) + 3000, 524160], dtype=np.int64)
    man, exp = bias_to_manexp(v.astype(np.float64))
    got = quantise_bias(torch.tensor(v, dtype=torch.float64)).numpy()
    np.testing.assert_array_equal(got, man * 2.0**exp)
    big = np.array([2**21 + 5, -(2**21) - 3, 2**22, 17, -(2**21)], dtype=np.int32)
    want, _ = overflow_signed(big.copy(), bits=21)
    np.testing.assert_array_equal(_wrap(torch.tensor(big, dtype=torch.float64), 21).numpy(), want)


def test_twin_trains_through_straight_through_estimators():
    """Gradients reach every trainable weight; the forward pass stays the chip's integers."""
    spec = _with_offsets(NetworkSpec.random(41, 32, 9, seed=6, guard=guard_for(41, 9)), 6)
    net = SpikingQNetwork(spec, dynamics=LoihiTwin(LoihiMapping()))
    x = torch.from_numpy(_inputs(np.random.default_rng(6), 16, 41))
    q, r = net(x)
    counts = r.out_counts.detach()
    assert torch.equal(counts, counts.round())  # integer spike counts forward
    with torch.no_grad():
        hard = net(x, surrogate=False)[1].out_counts
    assert torch.equal(counts, hard)  # the surrogate changes gradients only
    (q.sum() + r.hidden_counts.sum()).backward()
    for name in ("w_h", "b_h", "w_o", "b_o"):
        g = getattr(net, name).grad
        assert g is not None and torch.isfinite(g).all() and g.abs().sum() > 0, name


def test_twin_gradient_follows_the_loss():
    """A few steps of gradient descent on the twin raise the spike count of a chosen output."""
    spec = NetworkSpec.random(41, 32, 9, seed=7)
    net = SpikingQNetwork(spec, dynamics=LoihiTwin(LoihiMapping()))
    x = torch.from_numpy(_inputs(np.random.default_rng(7), 32, 41))
    opt = torch.optim.Adam([net.w_h, net.w_o, net.b_o], lr=0.02)
    with torch.no_grad():
        before = net(x, surrogate=False)[1].out_counts[:, 4].mean()
    for _ in range(15):
        _, r = net(x)
        loss = -r.out_counts[:, 4].mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        after = net(x, surrogate=False)[1].out_counts[:, 4].mean()
    assert after > before + 1.0, (before, after)


def test_surrogate_is_the_projects():
    """The twin's spikes go through the project's fast-sigmoid surrogate, nothing of its own."""
    spec = NetworkSpec.random(8, 16, 4, seed=8)
    twin = LoihiTwin(LoihiMapping())
    p = window_params(spec)
    p.w_o.requires_grad_(True)
    x = torch.rand(4, 8, dtype=torch.float64)
    a = twin.window(p, x, spec, spike_fn=surrogate_spike(10.0)).out_counts.sum()
    (ga,) = torch.autograd.grad(a, p.w_o)
    b = twin.window(p, x, spec, spike_fn=surrogate_spike(2.0)).out_counts.sum()
    (gb,) = torch.autograd.grad(b, p.w_o)
    assert float(a.detach()) == float(b.detach()) and not torch.allclose(
        ga, gb
    )  # alpha shapes grads only


def test_coincident_guard_inhibition_does_not_wrap_the_chip_input():
    """Three guard neurons of one action spiking together: the chip still silences the action.

    With every hidden -> output weight equal, the guard's inhibition is ~64x the largest of
    them, so the automatic fan-out would be its old cap of 56 copies; three guard neurons
    (obstacle, no-fly, velocity, all towards x+) then add 3 * 56 * 255 * 64 > 2^21 to the
    output's 21-bit input: nengo-loihi wrapped it ("Overflow in q0") and the blocked action
    fired at the maximum rate and won. The fan-out is now bounded by what the input holds.
    """
    import warnings

    from qnm_hw.env.layout import DIRECTION_ACTIONS

    spec = NetworkSpec.random(41, 16, 9, seed=1)
    spec = spec.replace(w_out=np.full_like(spec.w_out, 0.1)).with_guard(guard_for(41, 9))
    x = np.full((N_AGENTS, 41), 0.3, dtype=np.float32)
    for field in ("obstacle_proximity", "nofly_proximity", "velocity"):
        x[:, OBS_LAYOUT[field].start] = 0.95  # x+ blocked three ways at once
    backend = LoihiBackend(load_profile("loihi-emu"), LoihiOptions())
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with backend.build(spec, N_AGENTS) as runner:
            emu = runner.decide(x)
    assert not [str(w.message) for w in caught if "Overflow" in str(w.message)]
    blocked = DIRECTION_ACTIONS[0]
    assert (spec.action_counts(emu.spike_counts)[:, blocked] == 0).all()
    assert (emu.actions != blocked).all()
    assert _compare(spec, x)["out"] == 0  # the twin agrees with the chip here too


def test_a_fixed_fanout_past_the_accumulator_limit_is_refused():
    from qnm_hw.core.errors import ConfigError
    from qnm_hw.hardware.neuromorphic.loihi_twin import guard_fanout_limit

    spec = NetworkSpec.random(41, 16, 9, seed=1, guard=guard_for(41, 9))
    limit = guard_fanout_limit(spec)
    assert 1 <= limit < 56
    assert LoihiMapping(guard_fanout=limit).fanout(spec) == limit
    with pytest.raises(ConfigError, match="at most"):
        LoihiMapping(guard_fanout=limit + 1).fanout(spec)


def test_finetune_keeps_the_weights_that_agree_best_on_held_out_decisions():
    """Labels the network cannot learn without unlearning the held-out ones: it keeps the best.

    Fitting random labels moves the network away from its own decisions; scored on held-out
    rows labelled with those decisions, no iterate beats the untuned weights, so they come
    back, while the last iterate (no validation) has drifted.
    """
    rng = np.random.default_rng(8)
    spec = NetworkSpec.random(41, 32, 9, seed=8, guard=guard_for(41, 9))
    twin = LoihiTwin(LoihiMapping())
    fit, held = _inputs(rng, 96, 41), _inputs(rng, 48, 41)

    def actions(s, x):
        with torch.no_grad():
            q, _ = SpikingQNetwork(s, dynamics=twin)(torch.from_numpy(x), surrogate=False)
        return q.numpy().argmax(1)

    own = actions(spec, held)
    noise = rng.integers(0, 9, len(fit))
    kw = {"iters": 40, "batch": 48, "lr": 0.02, "dynamics": twin}
    drifted = margin_finetune(spec, fit, noise, **kw)
    scores: dict[str, float] = {}
    kept = margin_finetune(
        spec, fit, noise, validation=(held, own), check_every=10, scores=scores, **kw
    )
    assert np.mean(actions(drifted, held) == own) < 0.9
    assert np.mean(actions(kept, held) == own) == 1.0
    # The held-out scores it reports are those of the start and of the weights it returned.
    assert scores == {"start": 1.0, "returned": 1.0, "iterations": 40}
    tuned: dict[str, float] = {}
    back = margin_finetune(spec, fit, noise, validation=(held, noise[:48]), scores=tuned, **kw)
    assert tuned["start"] == np.mean(actions(spec, held) == noise[:48])
    assert tuned["returned"] == np.mean(actions(back, held) == noise[:48]) > tuned["start"]
    # Early stopping: the untuned weights already agree fully, so no check can find better
    # ones and two checks in a row end the fine-tune, with the same weights as the full run.
    stopped: dict[str, float] = {}
    early = margin_finetune(
        spec, fit, noise, validation=(held, own), check_every=10, patience=2, scores=stopped, **kw
    )
    assert stopped == {"start": 1.0, "returned": 1.0, "iterations": 20}
    assert np.array_equal(early.w_out, kept.w_out) and np.array_equal(early.w_hidden, kept.w_hidden)
    # While checks keep finding better weights, patience does not stop the fine-tune early.
    going: dict[str, float] = {}
    margin_finetune(spec, fit, noise, validation=(held, noise[:48]), patience=1, scores=going, **kw)
    assert going["returned"] > going["start"] and going["iterations"] == 40
