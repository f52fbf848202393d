"""Does training on nengo-cpu with a spike-count margin make the policy port to Loihi, at no cost?

Paired by seed, demo preset: each seed trained twice on nengo-cpu (torch-lif), once with
``[neuro] count_margin = 0`` (``off``) and once with ``--margin`` and ``--weight`` (``on``: the
hinge :meth:`qnm_hw.spiking.learner.SpikingDQN.count_margin_loss` beside the TD loss),
everything else equal. Each trained policy is exported as a bundle and, on the port's reference
backends (``aer-statevector`` + the network as trained), run for ``--episodes`` evaluation
episodes (the run's evaluation seeds, disjoint from its training seeds): return, coverage and
violation rate, and on the same recorded decisions the greedy action of the untuned network on
the Loihi emulator's bit-exact twin at each refractory period the port may choose (nengo-loihi's
rounding of 2 ms, and 1 ms), and the reference's spike counts: the lead of its greedy action
(its margin), and the counts of the greedy and the runner-up action.

Per metric: the mean paired difference ``on - off`` over seeds with a 95% t-interval and the
exact two-sided Wilcoxon signed-rank p (scipy). The full port with its fine-tune step is
``qnm-hw port`` on a bundle (README "Porting a trained policy").

Run (about 2 minutes a run on 2 busy cores; a finished run is reused)::

    .venv/bin/python -m bench.port_count_margin --seeds 0,1,2,3,4 --work runs/count-margin

Writes ``bench/results/ports/nengo_count_margin_training.{json,md}`` (margin 4, weight 0.3;
another margin's: ``..._mM_wW.{json,md}``, a decimal point as ``p``). The choice of the demo
preset's margin and its protocol: ``docs/decisions/count-margin-default.md``.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np
import torch
from scipy import stats

from bench.common import RESULTS, machine
from bench.hybrid_experiment import t_interval
from qnm_hw.core.atomic import write_bytes_atomic, write_json_atomic
from qnm_hw.core.config import load_config
from qnm_hw.evaluation import port
from qnm_hw.evaluation.bundle import export_bundle, load_bundle
from qnm_hw.hardware.neuromorphic import declared_dynamics, load_backend
from qnm_hw.runs.driver import make_env, with_settings
from qnm_hw.spiking.learner import SpikingQNetwork

OUT = RESULTS / "ports" / "nengo_count_margin_training"
METRICS = (
    "return",
    "coverage",
    "violation_rate",
    "agreement_2ms",
    "agreement_1ms",
    "thin_0_1",
    "winner_spikes",
    "runner_up_spikes",
)


def _train(work: Path, arm: str, seed: int, neuro: dict[str, float]) -> Path:
    """Train (or reuse) one demo-preset run on nengo-cpu and export its bundle."""
    from qnm_hw.evaluation.compare.tasks import RunTask, run_task

    out = work / arm / f"seed-{seed}"
    cfg = with_settings(
        load_config("demo", overrides={"seed": seed, "out": str(out), "neuro": neuro})
    )
    run_task(RunTask(arm, seed, str(out), cfg.model_dump(mode="json"), eval_episodes=0))
    bundle = work / arm / f"bundle-{seed}"
    if not (bundle / "manifest.json").exists():
        export_bundle(out, bundle)
    return bundle


def _greedy(spec: Any, dynamics: Any, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    net = SpikingQNetwork(spec, dynamics=dynamics)
    with torch.no_grad():
        q, r = net(torch.from_numpy(x), surrogate=False)
    return q.numpy().argmax(axis=1), net.action_counts(r.out_counts).numpy()


def measure(bundle_dir: Path, episodes: int) -> dict[str, Any]:
    """Reference episodes of one bundle: metrics, chip agreement untuned, count margins."""
    bundle = load_bundle(bundle_dir)
    ref, _ = port._bind(bundle, port.REFERENCE[0], port._reference_profile(bundle), [])
    env = make_env(bundle.config)
    try:
        rows, traces = port._evaluate(ref, env, bundle.config.seed, episodes)
        x, labels = port._labelled(ref, traces)
    finally:
        ref.close()
        env.close()
    twin = load_backend("loihi-emu").dynamics()
    _, counts = _greedy(bundle.spec, declared_dynamics("torch-lif"), x)
    top = np.sort(counts, axis=1)
    lead = top[:, -1] - top[:, -2]
    res: dict[str, Any] = {k: float(np.mean([r[k] for r in rows])) for k in METRICS[:3]}
    for tau_ref in twin.refractory_choices(bundle.spec):
        spec = bundle.spec.replace(tau_ref=tau_ref).with_guard(bundle.spec.guard)
        res[f"agreement_{tau_ref * 1e3:g}ms"] = float(np.mean(_greedy(spec, twin, x)[0] == labels))
    res["thin_0_1"] = float(np.mean(lead <= 1))
    res["lead_mean"] = float(lead.mean())
    res["winner_spikes"] = float(top[:, -1].mean())
    res["runner_up_spikes"] = float(top[:, -2].mean())
    res["decisions"] = int(len(labels))
    return res


def paired(off: list[dict], on: list[dict]) -> dict[str, Any]:
    """Mean paired difference on - off per metric, 95% t-interval, Wilcoxon p."""
    out = {}
    for k in METRICS:
        d = np.array([b[k] - a[k] for a, b in zip(off, on, strict=True)])
        mean, low, high = t_interval(list(d)) if len(d) > 1 else (float(d.mean()),) * 3
        p = float(stats.wilcoxon(d).pvalue) if len(d) > 1 and np.any(d != 0) else 1.0
        out[k] = {
            "off_mean": float(np.mean([a[k] for a in off])),
            "on_mean": float(np.mean([b[k] for b in on])),
            "delta_mean": mean,
            "ci95": [low, high],
            "wilcoxon_p": p,
        }
    return out


def _markdown(r: dict[str, Any]) -> str:
    lines = [
        "# Nengo-trained policies with a spike-count margin, on the Loihi emulator",
        "",
        f"Demo preset, seeds {r['seeds']}, `[neuro] count_margin = {r['on']['count_margin']}`, "
        f"`count_margin_weight = {r['on']['count_margin_weight']}` (on) against margin 0 "
        f"(off); {r['episodes']} evaluation episodes per seed on the port's reference backends; "
        "agreement = the untuned network on the emulator's bit-exact twin against the network "
        "as trained, per decision; thin = share of decisions won by 0 or 1 spike; winner and "
        "runner-up spikes = the mean spike count of the greedy action's population and of the "
        "next one's (8 neurons, 20 steps), on the network as trained.",
        "",
        "| metric | off | on | on - off | 95% CI | Wilcoxon p |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for k, v in r["paired"].items():
        lo, hi = v["ci95"]
        lines.append(
            f"| {k} | {v['off_mean']:.4g} | {v['on_mean']:.4g} | {v['delta_mean']:+.4g} | "
            f"[{lo:+.3g}, {hi:+.3g}] | {v['wilcoxon_p']:.3g} |"
        )
    lines += ["", "| seed | arm | " + " | ".join(METRICS) + " |", "|---" * (len(METRICS) + 2) + "|"]
    for arm in ("off", "on"):
        for s, row in zip(r["seeds"], r["per_seed"][arm], strict=True):
            vals = " | ".join(f"{row[k]:.4g}" for k in METRICS)
            lines.append(f"| {s} | {arm} | {vals} |")
    return "\n".join(lines) + "\n"


def result_path(margin: float, weight: float) -> Path:
    """Where a margin's results go: :data:`OUT` for the first one measured (4, 0.3)."""
    if (margin, weight) == (4.0, 0.3):
        return OUT
    # No dot in the name: the caller adds the suffix (with_suffix would eat "0.3"'s ".3").
    return OUT.with_name(f"{OUT.name}_m{margin:g}_w{weight:g}".replace(".", "p"))


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0,1,2,3,4")
    ap.add_argument("--work", default="runs/count-margin")
    ap.add_argument("--episodes", type=int, default=6)
    ap.add_argument("--margin", type=float, default=4.0)
    ap.add_argument("--weight", type=float, default=0.3)
    a = ap.parse_args(argv)
    seeds = [int(s) for s in a.seeds.split(",")]
    # "off" is margin 0 whatever the preset says (the demo preset trains with a margin).
    arms = {
        "off": {"count_margin": 0.0},
        "on": {"count_margin": a.margin, "count_margin_weight": a.weight},
    }
    folders = {"off": "off", "on": f"on-m{a.margin:g}-w{a.weight:g}"}
    per_seed: dict[str, list[dict]] = {"off": [], "on": []}
    for seed in seeds:
        for arm, neuro in arms.items():
            bundle = _train(Path(a.work), folders[arm], seed, neuro)
            per_seed[arm].append(measure(bundle, a.episodes))
            print(arm, seed, per_seed[arm][-1], flush=True)
    result = {
        "seeds": seeds,
        "episodes": a.episodes,
        "on": {"count_margin": a.margin, "count_margin_weight": a.weight},
        "per_seed": per_seed,
        "paired": paired(per_seed["off"], per_seed["on"]),
        "machine": machine(),
    }
    out = result_path(a.margin, a.weight)
    write_json_atomic(out.with_suffix(".json"), result)
    write_bytes_atomic(out.with_suffix(".md"), _markdown(result).encode("utf-8"))
    print(_markdown(result))
    return result


if __name__ == "__main__":
    main()
