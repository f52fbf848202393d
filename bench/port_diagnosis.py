"""Why does a Nengo-trained policy disagree on the Loihi emulator? Each hypothesis, measured.

For a bundle trained on nengo-cpu, on the port's own episodes (the reference policy's
calibration episodes, seeds from ``seed + 7919``: the first ones to fit, the last
``VALIDATION_EPISODES`` held out, exactly as :func:`qnm_hw.evaluation.port._finetune` splits
them; labels are the reference network's greedy actions):

* **overflow**: the automatic guard fan-out against :func:`guard_fanout_limit`, and the largest
  input the guard neurons of one action put into an output when they spike together, as a
  fraction of the 21-bit accumulator (above 1 it wraps);
* **weight discretisation alone**: Nengo's LIF running the chip's rounded hidden -> output
  weights (8-bit mantissa, the block's exponent), against the reference;
* **the chip's dynamics**: the twin (integer state, whole-step refractory) on the same weights;
* **how fragile the policy's decisions are**: the reference against itself with 0.3% and 1%
  relative noise on its weights, and the spike-count margin of its decisions (0 = a tie, broken
  towards the lowest action index);
* **the fine-tune**: the last iterate of :func:`margin_finetune` (no held-out selection) on its
  own fit decisions and on the held-out ones;
* **the refractory period the chip executes** (:func:`choose_refractory`): held-out agreement
  at each of the twin's choices (2 ms: refractory delay 3, nengo-loihi's rounding; 1 ms: delay
  2), and, as a measure of how much the decisions hang on the discretisation itself, Nengo's own
  LIF at half the time step (0.5 ms, 40 steps: the same 20 ms window);
* **other fine-tune objectives** (``finetune_objectives``), each from the chosen refractory
  period, 150 Adam steps, scored on the held-out decisions every 25: the port's margin hinge at
  two learning rates; distilling the reference's whole per-action spike-count vector (soft-target
  cross-entropy at temperature 2, Hinton et al. 2015; count MSE); a ranking hinge that encodes
  argmax's tie rule (the label must beat every lower-index action by a spike and the others by
  0, plus a margin); each with L2-SP, a pull towards the starting weights (Li et al. 2018,
  "Explicit inductive bias for transfer learning"); and the margin hinge trained through Nengo's
  LIF instead of the twin (wider margins on the reference's own dynamics).

Run: ``.venv/bin/python -m bench.port_diagnosis BUNDLE`` (writes
``bench/results/ports/nengo_to_loihi_diagnosis.json``).
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

from qnm_hw.core.atomic import write_json_atomic
from qnm_hw.evaluation import port
from qnm_hw.evaluation.bundle import load_bundle
from qnm_hw.hardware.neuromorphic import load_backend
from qnm_hw.hardware.neuromorphic.dynamics import NengoLIF
from qnm_hw.hardware.neuromorphic.loihi_twin import (
    MAX_FANOUT,
    Q_BITS,
    W_INT_MAX,
    discretise,
    guard_fanout_limit,
)
from qnm_hw.runs.driver import make_env
from qnm_hw.spiking.learner import SpikingQNetwork, choose_refractory, margin_finetune

OUT = Path(__file__).parent / "results" / "ports" / "nengo_to_loihi_diagnosis.json"
#: The weight steps of the last-iterate fine-tune measured: the port's maximum when it ran them
#: by default (300; ``port --finetune-steps`` now, docs/decisions/port-finetune-default.md).
LAST_ITERATE_STEPS = 300


def _actions(spec, dynamics, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    net = SpikingQNetwork(spec, dynamics=dynamics)
    with torch.no_grad():
        q, r = net(torch.from_numpy(x), surrogate=False)
    return q.numpy().argmax(axis=1), net.action_counts(r.out_counts).numpy()


def _noisy(spec, rel: float, rng: np.random.Generator):
    def jitter(w):
        return (w * (1.0 + rel * rng.standard_normal(w.shape))).astype(np.float32)

    s = spec.replace(w_hidden=jitter(spec.w_hidden), w_out=jitter(spec.w_out))
    return s.with_guard(spec.guard)


def _data(bundle, folder: Path, n: int = port.CALIBRATION_EPISODES):
    """The port's calibration episodes, split as the port splits them (fit, held out).

    ``n`` other than the port's: the same episode seeds, the last VALIDATION_EPISODES of the
    ``n`` held out.
    """
    ref, _ = port._bind(bundle, port.REFERENCE[0], port._reference_profile(bundle), [])
    env = make_env(bundle.config)
    try:
        _, traces = port._evaluate(ref, env, bundle.config.seed + 7919, n)
        k = n - port.VALIDATION_EPISODES
        return port._labelled(ref, traces[:k]), port._labelled(ref, traces[k:])
    finally:
        ref.close()
        env.close()


def _loss(kind: str, c: torch.Tensor, teacher: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """One fine-tune objective on action counts ``c`` against the reference's counts/labels."""
    fn = torch.nn.functional
    one_hot = fn.one_hot(y, c.shape[1]).bool()
    own = c.gather(1, y[:, None])
    if kind == "margin":  # the port's: hinge on count[label] - max_other >= 2, + 0.1 CE
        other = c.masked_fill(one_hot, -1e9).max(1).values
        return torch.relu(2.0 - (own[:, 0] - other)).mean() + 0.1 * fn.cross_entropy(c, y)
    if kind == "soft":  # soft-target cross-entropy on the count vector, T = 2
        return -(fn.softmax(teacher / 2.0, 1) * fn.log_softmax(c / 2.0, 1)).sum(1).mean()
    if kind == "mse":
        return ((c - teacher) ** 2).mean()
    # "rank": argmax's tie rule (lower-index actions beaten by 1 spike, the rest by 0) + 0.5
    need = (torch.arange(c.shape[1])[None] < y[:, None]).to(c.dtype) + 0.5
    return torch.relu(need - (own - c)).masked_fill(one_hot, 0.0).sum(1).mean()


def _objective(ref, spec, twin, fit, val, kind, lr, l2sp=0.0, nengo=False, iters=150) -> dict:
    """Held-out agreement of one fine-tune objective: at the start, its best step, the last.

    ``spec`` (the chosen refractory period) is trained through the twin, or with ``nengo`` the
    reference ``ref`` through Nengo's LIF; either is judged on the twin as ``spec``.
    """
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    net = (
        SpikingQNetwork(ref, dynamics=NengoLIF()) if nengo else SpikingQNetwork(spec, dynamics=twin)
    )
    judge = SpikingQNetwork(spec, dynamics=twin)
    params = [net.w_h, net.b_h, net.w_o, net.b_o]
    start = [p.detach().clone() for p in params]
    opt = torch.optim.Adam(params, lr=lr)
    with torch.no_grad():
        teacher = _actions(ref, NengoLIF(), fit[0])[1]
    teacher = torch.from_numpy(teacher)
    x, y = torch.from_numpy(fit[0]), torch.from_numpy(fit[1])

    def held_out():
        judge.load_state_dict(net.state_dict())
        with torch.no_grad():
            q, _ = judge(torch.from_numpy(val[0]), surrogate=False)
        return float(np.mean(q.numpy().argmax(1) == val[1]))

    scores = [held_out()]
    for it in range(1, iters + 1):
        idx = torch.from_numpy(rng.integers(0, len(x), 128))
        _, r = net(x[idx])
        loss = _loss(kind, net.action_counts(r.out_counts), teacher[idx], y[idx])
        loss = loss + l2sp * sum(((p - p0) ** 2).sum() for p, p0 in zip(params, start, strict=True))
        opt.zero_grad()
        loss.backward()
        opt.step()
        if it % 25 == 0:
            scores.append(held_out())
    best = int(np.argmax(scores))
    return {"start": scores[0], "best": scores[best], "best_step": 25 * best, "last": scores[-1]}


OBJECTIVES = {
    "margin hinge + 0.1 CE (the port's), lr 3e-3": ("margin", 3e-3, 0.0, False),
    "margin hinge + 0.1 CE, lr 3e-4": ("margin", 3e-4, 0.0, False),
    "soft-target CE on counts (T 2), lr 3e-4": ("soft", 3e-4, 0.0, False),
    "soft-target CE + L2-SP 1.0, lr 3e-4": ("soft", 3e-4, 1.0, False),
    "count MSE + L2-SP 1.0, lr 3e-5": ("mse", 3e-5, 1.0, False),
    "tie-aware ranking hinge + L2-SP 0.1, lr 3e-4": ("rank", 3e-4, 0.1, False),
    "margin hinge through Nengo's LIF, lr 3e-4": ("margin", 3e-4, 0.0, True),
}


def _refractory(spec, twin, fit, val) -> dict:
    """Held-out agreement at each refractory choice, the choice, and Nengo at half the dt."""
    chosen, on_fit = choose_refractory(spec, *fit, twin)
    held = {}
    for t in twin.refractory_choices(spec):
        s = spec.replace(tau_ref=t).with_guard(spec.guard)
        held[f"{t * 1e3:g} ms"] = float(np.mean(_actions(s, twin, val[0])[0] == val[1]))
    half = spec.replace(dt=spec.dt / 2, steps=2 * spec.steps)
    return chosen, {
        "fit_agreement": {f"{t * 1e3:g} ms": a for t, a in on_fit.items()},
        "held_out_agreement": held,
        "chosen_ms": chosen.tau_ref * 1e3,
        "nengo_lif_at_half_the_time_step": float(
            np.mean(_actions(half, NengoLIF(), val[0])[0] == val[1])
        ),
    }


def main(bundle_dir: str) -> dict:
    bundle = load_bundle(bundle_dir)
    spec = bundle.spec
    with tempfile.TemporaryDirectory() as tmp:  # the reference profile the port writes
        (x_fit, y_fit), (x_val, y_val) = _data(bundle, Path(tmp))
    twin = load_backend("loihi-emu").dynamics()
    rng = np.random.default_rng(0)
    agree = lambda s, dyn, x, y: float(np.mean(_actions(s, dyn, x)[0] == y))  # noqa: E731

    chip = discretise(spec, twin.mapping)
    h = spec.n_hidden
    if spec.guard is None:
        raise SystemExit("this diagnosis is about the guard's inhibition: the bundle has no guard")
    guard_in = (-np.clip(chip.w_int[h:].numpy(), None, 0).sum(axis=0)).max()
    # The fan-out before the accumulator bound (ceil of guard / hidden weight, at most 56): its
    # copies are the block's largest weights, so n of them together put n * R * W_INT_MAX in.
    eff_w = spec.effective()["gain_out"][:, None]
    ratio = np.abs(eff_w * spec.guard.w_out).max() / np.abs(eff_w * spec.w_out).max()
    r_old = int(min(MAX_FANOUT, max(1, np.ceil(ratio))))
    n_g = int((np.asarray(spec.guard.w_out) < 0).sum(axis=1).max())
    gain = spec.effective()["gain_out"][:, None]
    rounded = (chip.w_int[:h].numpy().T / chip.w_factor[0] / gain).astype(np.float32)
    _, counts = _actions(spec, NengoLIF(), x_val)
    top = np.sort(counts, axis=1)
    margin = (top[:, -1] - top[:, -2]).astype(int)
    tuned = margin_finetune(spec, x_fit, y_fit, iters=LAST_ITERATE_STEPS, seed=0, dynamics=twin)
    fit, val = (x_fit, y_fit), (x_val, y_val)
    chosen, refractory = _refractory(spec, twin, fit, val)
    objectives = {}
    for name, (kind, lr, l2sp, nengo) in OBJECTIVES.items():
        objectives[name] = _objective(spec, chosen, twin, fit, val, kind, lr, l2sp, nengo)
        print(name, objectives[name], flush=True)
    result = {
        "bundle": Path(bundle_dir).name,
        "trained_on": str(bundle.config.neuro.backend),
        "decisions": {"fit": int(len(y_fit)), "held_out": int(len(y_val))},
        "overflow": {
            "guard_fanout": twin.mapping.fanout(spec),
            "guard_fanout_limit": guard_fanout_limit(spec),
            "coincident_guard_input_over_2^21": float(guard_in / 2**Q_BITS),
            "guard_fanout_before_the_bound": r_old,
            "its_coincident_guard_input_bound_over_2^21": n_g * r_old * W_INT_MAX / 2**Q_BITS,
        },
        "held_out_agreement": {
            "nengo_lif_with_chip_rounded_weights": agree(
                spec.replace(w_out=rounded).with_guard(spec.guard), NengoLIF(), x_val, y_val
            ),
            "loihi_twin_untuned": agree(spec, twin, x_val, y_val),
            "reference_with_0.3pct_weight_noise": agree(
                _noisy(spec, 0.003, rng), NengoLIF(), x_val, y_val
            ),
            "reference_with_1pct_weight_noise": agree(
                _noisy(spec, 0.01, rng), NengoLIF(), x_val, y_val
            ),
        },
        "reference_margin_fraction": {str(m): float(np.mean(margin == m)) for m in range(4)},
        "finetune_last_iterate": {
            "iterations": LAST_ITERATE_STEPS,
            "fit_before": agree(spec, twin, x_fit, y_fit),
            "fit_after": agree(tuned, twin, x_fit, y_fit),
            "held_out_before": agree(spec, twin, x_val, y_val),
            "held_out_after": agree(tuned, twin, x_val, y_val),
        },
        "refractory": refractory,
        "finetune_objectives": {"from_refractory_ms": chosen.tau_ref * 1e3, **objectives},
    }
    write_json_atomic(OUT, result)
    print(result)
    return result


if __name__ == "__main__":
    main(sys.argv[1])
