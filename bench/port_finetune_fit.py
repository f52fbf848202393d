"""Does the port's fine-tune fit its own fit decisions? Is the twin's re-discretisation to blame?

On a Nengo-trained bundle, from the refractory period the port chooses (:func:`choose_refractory`),
on the port's own calibration split (:func:`bench.port_diagnosis._data`: fit decisions, held-out
decisions; labels the reference's greedy actions), the port's objective (margin hinge + 0.1 CE,
:func:`qnm_hw.spiking.learner.margin_finetune`'s loss) is trained with Adam for ``--iters`` steps
at ``--lr`` on minibatches of ``--batch``, twice:

* ``rediscretised``: through the Loihi twin as the port trains, every step discretising the
  current weights as the chip build would (w_scale, thresholds and bias scales follow the
  weights; the straight-through gradient does not see them move);
* ``frozen_scales``: through the twin with every scale, threshold and exponent of the start
  frozen, only the integer weights re-rounded from the current real weights at the frozen
  factor, so the forward the gradient differentiates is the one it steps.

Every ``--every`` steps: agreement on the fit and held-out decisions of the network as the chip
builds it (re-discretised), and for the frozen run also under its frozen scales. If freezing
fits the fit set and the re-discretised run does not, the jumps were the cause; if both fit
and both lose held-out decisions, the fine-tune overfits. ``--episodes 48,240`` repeats the
re-discretised run on more calibration episodes (the same seeds, the last 12 held out): if
only the small fit set is fitted, more data does not rescue the objective.

Run: ``.venv/bin/python -m bench.port_finetune_fit BUNDLE --iters 400 --episodes 48,240`` (writes
``bench/results/ports/finetune_fit.json``).
"""

from __future__ import annotations

import argparse
import copy
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

from bench.port_diagnosis import _data
from qnm_hw.core.atomic import write_json_atomic
from qnm_hw.evaluation import port
from qnm_hw.evaluation.bundle import load_bundle
from qnm_hw.hardware.neuromorphic import load_backend
from qnm_hw.hardware.neuromorphic import loihi_twin as lt
from qnm_hw.spiking.learner import (
    SpikingQNetwork,
    choose_refractory,
    finetune_loss,
    greedy_agreement,
)

OUT = Path(__file__).parent / "results" / "ports" / "finetune_fit.json"


class FrozenScaleTwin(lt.LoihiTwin):
    """The Loihi twin with the start's discretisation scales frozen (integer weights re-rounded)."""

    def __init__(self, mapping: lt.LoihiMapping, spec: Any) -> None:
        super().__init__(mapping)
        self.base = lt.discretise(spec, mapping)
        chip = mapping.chip_spec(spec)
        eff = chip.effective()
        syns = [eff["gain_out"][:, None] * chip.w_out, eff["gain_out"][:, None] * chip.guard.w_out]
        w_max = max(float(np.abs(np.asarray(w, np.float64) / spec.dt).max()) for w in syns)
        self.info = lt._compartment(spec, eff["bias_out"], w_max, True).discretize_info
        self.fanout = mapping.fanout(spec)

    def _chip(self, p: Any, spec: Any, device: str) -> lt.ChipParams:
        def loihi(t: torch.Tensor) -> np.ndarray:  # as nengo-loihi: transform / dt, [pre, post]
            return (t.detach().numpy().astype(np.float64) / spec.dt).T.astype(np.float32)

        gain = (p.gain_o * spec.threshold)[:, None]
        w_h, _ = lt._synapse(loihi(gain * p.w_o), self.info, spec.dt)
        w_g, _ = lt._synapse(loihi(gain * p.w_go / self.fanout), self.info, spec.dt)
        chip = copy.copy(self.base)
        chip.w_int = torch.as_tensor(np.concatenate([w_h, w_g * self.fanout]), dtype=torch.float64)
        return chip


def trajectory(start, twin, train_dyn, fit, val, a) -> list[dict[str, Any]]:
    """Agreement every ``a.every`` steps of one fine-tune run."""
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    net = SpikingQNetwork(start, dynamics=train_dyn)
    judge = SpikingQNetwork(start, dynamics=twin)
    opt = torch.optim.Adam([net.w_h, net.b_h, net.w_o, net.b_o], lr=a.lr)
    x, y = torch.from_numpy(fit[0]), torch.from_numpy(fit[1])
    rows = []
    for it in range(a.iters + 1):
        if it % a.every == 0:
            judge.load_state_dict(net.state_dict())
            row = {"step": it, "fit": greedy_agreement(judge, *fit)}
            row["held_out"] = greedy_agreement(judge, *val)
            if train_dyn is not twin:
                row["fit_frozen"] = greedy_agreement(net, *fit)
                row["held_out_frozen"] = greedy_agreement(net, *val)
            rows.append(row)
            print(row, flush=True)
        if it < a.iters:
            idx = torch.from_numpy(rng.integers(0, len(x), a.batch))
            loss = finetune_loss(net, x[idx], y[idx], margin=2.0)  # the port's margin
            opt.zero_grad()
            loss.backward()
            opt.step()
    return rows


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("bundle")
    ap.add_argument("--iters", type=int, default=600)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--every", type=int, default=100)
    ap.add_argument("--episodes", default=str(port.CALIBRATION_EPISODES))
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    bundle = load_bundle(a.bundle)
    twin = load_backend("loihi-emu").dynamics()
    result: dict[str, Any] = {
        "bundle": Path(a.bundle).name,
        "adam": {"iters": a.iters, "lr": a.lr, "batch": a.batch},
        "runs": {},
    }
    for i, n in enumerate(int(e) for e in a.episodes.split(",")):
        with tempfile.TemporaryDirectory() as tmp:
            fit, val = _data(bundle, Path(tmp), n)
        if i == 0:  # the refractory period the port chooses, on its own fit decisions
            start, _ = choose_refractory(bundle.spec, *fit, twin)
            result["refractory_ms"] = start.tau_ref * 1e3
        runs = {"rediscretised": twin}
        if i == 0:
            runs["frozen_scales"] = FrozenScaleTwin(twin.mapping, start)
        for name, dyn in runs.items():
            result["runs"][f"{n} episodes, {name}"] = {
                "decisions": {"fit": int(len(fit[1])), "held_out": int(len(val[1]))},
                "trajectory": trajectory(start, twin, dyn, fit, val, a),
            }
            write_json_atomic(OUT, result)
    return result


if __name__ == "__main__":
    main()
