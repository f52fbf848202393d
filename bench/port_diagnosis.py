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
  own fit decisions and on the held-out ones.

Run: ``.venv/bin/python -m bench.port_diagnosis BUNDLE`` (writes
``bench/results/ports/nengo_to_loihi_diagnosis.json``).
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

from qnm_hw.agent.learner import SpikingQNetwork, margin_finetune
from qnm_hw.algorithms.base import portable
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

OUT = Path(__file__).parent / "results" / "ports" / "nengo_to_loihi_diagnosis.json"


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


def _data(bundle, folder: Path):
    """The port's calibration episodes, split as the port splits them (fit, held out)."""
    ref_neuro = port._reference_profile(bundle, folder)
    n = port.CALIBRATION_EPISODES
    cfg = port._config(
        bundle.config, port.REFERENCE[0], ref_neuro, n, bundle.config.seed + 7919, []
    )
    algo, _, traces = port._evaluate(cfg, bundle, n)
    try:
        k = n - port.VALIDATION_EPISODES
        ref = portable(algo)
        return port._labelled(ref, traces[:k]), port._labelled(ref, traces[k:])
    finally:
        algo.close()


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
    tuned = margin_finetune(spec, x_fit, y_fit, iters=port.FINETUNE_ITERS, seed=0, dynamics=twin)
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
            "iterations": port.FINETUNE_ITERS,
            "fit_before": agree(spec, twin, x_fit, y_fit),
            "fit_after": agree(tuned, twin, x_fit, y_fit),
            "held_out_before": agree(spec, twin, x_val, y_val),
            "held_out_after": agree(tuned, twin, x_val, y_val),
        },
    }
    write_json_atomic(OUT, result)
    print(result)
    return result


if __name__ == "__main__":
    main(sys.argv[1])
