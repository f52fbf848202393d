"""The port check: does a bundled policy still behave the same on target backends?

:func:`port_check` loads a bundle onto the reference backends (``aer-statevector`` + the
differentiable twin of the neuromorphic profile the policy was trained on, i.e. the network as
trained: Nengo's LIF for torch-lif/nengo-cpu, the Loihi twin for ``--neuro loihi-emu``) and onto
the targets, and compares them on the *same* evaluation episodes
(:func:`qnm_hw.runs.driver.episode_seed`, evaluation phase):

* **action agreement** — the reference episodes' recorded ``(observation, plan)`` rows are fed
  to both spiking runners, and their greedy actions compared decision by decision;
* **plan agreement** — at every re-planning step of the reference episodes, the total variation
  distance between the reference's exact plan distribution and the target's sampled one (all
  circuits in one backend call), beside the TVD that shot noise alone gives (a multinomial draw
  of the same shots from the exact distribution), so a reader can tell device error from sampling;
* **episode deltas** — return, coverage and violation rate, target minus reference per episode
  (paired by seed), with percentile-bootstrap 95% confidence intervals;
* **latency and modelled energy** per decision of each side (energy: the 45 nm operation model
  of :mod:`qnm_hw.hardware.neuromorphic.energy`, network + planner, not a measurement).

On the target, the circuit is compiled for the target's Target (noise-adaptive, by the backend)
and, when the target executes other dynamics than the network was trained for (a Nengo-trained
policy ported to the Loihi emulator), the network is fitted through the target's twin first,
on calibration episodes separate from the evaluation ones (:func:`_finetune`: the refractory
period the chip executes, and weight steps only when asked, ``finetune_steps``). A target that
cannot run here (``loihi`` without Intel NxSDK) is replaced by the reference for that half;
everything else of the report is still measured, and the verdict is ``incomplete``.

Verdict (thresholds configurable, :class:`PortThresholds`): ``pass`` if action agreement
>= 0.9 and the mean violation-rate increase <= the policy's safety delta (and the plan TVD
under its limit, if one is set); else ``fail``. The report is written as ``port_report.json``
and ``port_report.md`` beside a typed validation record ``validation.json``
(:class:`PortValidation`: which bundle, by its manifest's SHA-256, on which targets, which
verdict), all under ``--out``. The input bundle is never written: it may be read-only, shared,
or signed, and a port is a statement about the bundle, not a part of it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import pydantic
from pydantic import Field

from qnm_hw.core import registry
from qnm_hw.core.atomic import (
    check_name,
    check_output_path,
    read_regular,
    write_bytes_atomic,
    write_json_atomic,
)
from qnm_hw.core.errors import ConfigError, FileFormatError, UserError
from qnm_hw.core.provenance import utc_now
from qnm_hw.core.registry import Profile
from qnm_hw.core.threads import limit_threads
from qnm_hw.evaluation.bundle import load_bundle, manifest_digest
from qnm_hw.hardware import neuromorphic
from qnm_hw.hybrid import HybridPolicy, PortablePolicy, mask_distribution
from qnm_hw.runs.driver import episode_seed, make_env, run_policy_episode
from qnm_hw.spiking.learner import (
    SpikingQNetwork,
    choose_refractory,
    greedy_agreement,
    margin_finetune,
)

REFERENCE = ("aer-statevector", "torch-lif")


class PortCheckFailed(UserError):
    """The port check ran and the policy does not behave the same (CLI exit code 3)."""

    exit_code = 3


@dataclass(frozen=True)
class PortThresholds:
    """What a port must meet to pass.

    Attributes:
        min_action_agreement: Least fraction of decisions with the same greedy action.
        max_violation_increase: Largest mean violation-rate increase, target minus reference
            (None: the bundle's safety ``delta``).
        max_plan_tvd: Largest mean plan TVD (None: reported, not enforced).
    """

    min_action_agreement: float = 0.9
    max_violation_increase: float | None = None
    max_plan_tvd: float | None = None


class PortValidation(pydantic.BaseModel):
    """``validation.json``: what a port check established about which bundle.

    Attributes:
        bundle: The bundle folder (absolute).
        manifest_sha256: SHA-256 of the bundle's manifest, which lists every file's hash: the
            record is about exactly these bytes.
        quantum: Target quantum profile.
        neuro: Target neuromorphic profile.
        verdict: ``pass``, ``fail`` or ``incomplete``.
        date: When the check ran (UTC, ISO 8601).
        episodes: Evaluation episodes compared.
        action_agreement: Fraction of decisions with the same greedy action (None: not
            measured, the target cannot run here).
        report: The full report (``port_report.json``) beside this record.
    """

    model_config = pydantic.ConfigDict(extra="forbid", strict=True, frozen=True)

    format: Literal["qnm-hw-port-validation"] = "qnm-hw-port-validation"
    format_version: Literal[1] = 1
    bundle: str
    manifest_sha256: Annotated[str, Field(pattern=r"^[0-9a-f]{64}$")]
    quantum: str
    neuro: str
    verdict: Literal["pass", "fail", "incomplete"]
    date: str
    episodes: Annotated[int, Field(ge=1, le=1_000_000)]
    action_agreement: Annotated[float, Field(ge=0.0, le=1.0)] | None
    report: str


def read_validation(path: str | Path) -> PortValidation:
    """Read a ``validation.json`` back, strictly (one-line error on any doubt)."""
    raw = read_regular(path, 1 << 20, "port validation record")
    try:
        return PortValidation.model_validate_json(raw, strict=True)
    except pydantic.ValidationError as err:
        e = err.errors(include_url=False)[0]
        where = ".".join(str(p) for p in e["loc"]) or "(top level)"
        raise FileFormatError(f"port validation record {path}: {where}: {e['msg']}") from None


@dataclass
class PortResult:
    """The outcome of a port check: the report, where it went, and the verdict."""

    report: dict[str, Any]
    json_path: Path
    markdown_path: Path
    verdict: str
    unavailable: list[str]
    validation: PortValidation | None = None


def _profile_status(name: str, kind: str) -> tuple[Any, str | None]:
    profile = registry.load_profile(name)
    if profile.kind != kind:
        flag = "--quantum" if kind == "quantum" else "--neuro"
        raise ConfigError(
            f"backend {profile.name!r} is a {profile.kind} backend; {flag} needs a {kind} backend"
        )
    avail = registry.availability(profile)
    return profile, None if avail.ok else f"{profile.name}: {avail.reason}"


#: Reference episodes (seeds disjoint from the evaluation's) that a port fine-tunes on; the
#: last VALIDATION_EPISODES of them are held out to pick the fine-tuned weights.
CALIBRATION_EPISODES = 48
VALIDATION_EPISODES = 12
#: Weight steps of the fit through the target's twin (margin hinge + cross-entropy) a port runs
#: unless told otherwise (``port --finetune-steps N``): none. Every fine-tune measured (eight
#: objectives, margin-0 and count-margin policies, 36 to 228 calibration episodes) had its best
#: held-out score at its start and fell from the first check on, so the fit keeps the
#: refractory choice, its whole measured gain (docs/decisions/port-finetune-default.md).
DEFAULT_FINETUNE_STEPS = 0
#: The most weight steps a port may be asked for (``port --finetune-steps``).
MAX_FINETUNE_STEPS = 100_000
#: Held-out checks in a row (one per 25 steps) without better weights that end a fine-tune.
FINETUNE_PATIENCE = 2


def _bind(
    bundle: Any, quantum: Any, neuro: Any, mitigation: Any
) -> tuple[HybridPolicy, str | None]:
    """The bundle's policy (fresh planner state) on ``quantum`` + ``neuro``, each built once.

    ``mitigation``: a stack, or ``auto`` (the target's calibration record's recommendation;
    without a record it runs none, and the note says so). Returns the policy and that note.
    """
    policy = HybridPolicy.from_bundle(bundle)
    policy.keep_rasters = False  # the port reads decisions, never the hidden raster
    policy.on(quantum, neuro, calibration=bundle.config.quantum.calibration, mitigation=[])
    limit_threads()  # once the simulators are loaded, as every run does (make_algorithm)
    if mitigation != "auto":
        policy.set_mitigation(mitigation)
        return policy, None
    try:
        return policy, "auto: " + policy.set_mitigation("auto").name
    except ConfigError as err:
        return policy, f"auto could not be resolved ({err}); ran without mitigation"


ProgressFn = Callable[[str, int, int, dict[str, Any]], None]
"""(phase, steps done, steps in the phase, metrics), as :data:`qnm_hw.runs.driver.ProgressFn`.

Phases: ``reference episodes``, ``calibration episodes`` and ``quantisation fit`` (Loihi targets
only), ``target episodes``.
"""


def _evaluate(
    policy: HybridPolicy,
    env: Any,
    seed: int,
    episodes: int,
    progress: ProgressFn | None = None,
    phase: str = "",
) -> tuple[list[dict], list[dict]]:
    """Greedy episodes of a bound policy (seeds: the evaluation's of ``seed``); rows, traces."""
    rows, traces = [], []
    if progress is not None:
        progress(phase, 0, episodes, {})
    for k in range(episodes):
        ep_seed = episode_seed(seed, k, evaluation=True)
        res = run_policy_episode(env, policy, seed=ep_seed, record=True)
        rows.append({"eval_episode": k, **res.metrics})
        traces.append(res.trace)
        if progress is not None:
            progress(phase, k + 1, episodes, res.metrics)
    return rows, traces


def bootstrap_ci(
    deltas: np.ndarray, rng: np.random.Generator, n: int = 2000
) -> tuple[float, float]:
    """Percentile-bootstrap 95% interval of the mean of ``deltas``."""
    d = np.asarray(deltas, dtype=np.float64)
    if len(d) < 2:
        return float(d.mean()), float(d.mean())
    means = d[rng.integers(0, len(d), (n, len(d)))].mean(axis=1)
    return float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5))


def _plan_agreement(
    ref_algo: PortablePolicy, tgt_algo: PortablePolicy, traces, replan_every: int, shots: int, rng
) -> dict:
    """TVD between the reference's exact and the target's sampled plan distributions."""
    steps = [tr["obs"][t] for tr in traces for t in range(0, len(tr["obs"]), replan_every)]
    planner = tgt_algo.planner
    inputs = [planner.prepare(o) for o in steps]
    exact = np.concatenate([ref_algo.planner.distribution(i) for i in inputs])
    angles = np.concatenate([planner.angles(i) for i in inputs])
    feasible = np.concatenate([i.feasible for i in inputs])
    counts = tgt_algo.qbackend.sample_counts(planner.template, angles, shots=shots)
    sampled, _ = mask_distribution(counts / shots, feasible)
    tvd = 0.5 * np.abs(sampled - exact).sum(axis=1)
    # Shot noise alone: the same shots drawn from the exact *unmasked* distribution, then
    # post-selected like the target's (shots on infeasible plans are discarded there too).
    raw = np.clip(ref_algo.planner.engine.probabilities(angles), 0.0, None)
    noise = rng.multinomial(shots, raw / raw.sum(axis=1, keepdims=True)) / shots
    floor = 0.5 * np.abs(mask_distribution(noise, feasible)[0] - exact).sum(axis=1)
    return {
        "decisions": int(len(tvd)),
        "shots": int(shots),
        "tvd_mean": float(tvd.mean()),
        "tvd_median": float(np.median(tvd)),
        "tvd_p90": float(np.percentile(tvd, 90)),
        "shot_noise_tvd_mean": float(floor.mean()),
    }


def _compiled_info(algo: PortablePolicy) -> dict[str, Any]:
    c = algo.qbackend.compile(algo.planner.template)
    ops = dict(c.isa.count_ops())
    two_q = sum(v for k, v in ops.items() if k in ("cx", "ecr", "cz", "swap", "rzz", "iswap"))
    return {
        "layout": list(c.layout[: algo.planner.template.num_qubits]),
        "depth": int(c.isa.depth()),
        "two_qubit_gates": int(two_q),
        "ops": ops,
    }


def _mean(rows: list[dict], key: str) -> float | None:
    vals = [r[key] for r in rows if key in r and r[key] is not None]
    return float(np.mean(vals)) if vals else None


def _reference_profile(bundle: Any) -> Profile:
    """A profile executing the twin of the profile the bundle was trained on (in memory).

    That is the network as trained: Nengo's LIF for torch-lif/nengo-cpu, the Loihi twin for
    loihi-emu.
    """
    trained_on = str(bundle.config.neuro.backend)
    return Profile(
        name=f"twin-of-{Path(trained_on).stem}",
        kind="neuromorphic",
        implementation="twin",
        description=f"the differentiable twin of {trained_on} (port reference)",
        options={"of": trained_on},
        source="port reference",
    )


def _reference_name(bundle: Any) -> str:
    """How the report names the neuromorphic reference: the twin of the training profile."""
    return f"twin of {bundle.config.neuro.backend} ({bundle.spec.dynamics})"


def _port_folder(bundle_path: str | Path, quantum: str, neuro: str, out: str | Path | None):
    """The target profiles, what keeps either from running here, and the report folder."""
    q_profile, q_missing = _profile_status(quantum, "quantum")
    n_profile, n_missing = _profile_status(neuro, "neuromorphic")
    for name, kind in zip(REFERENCE, ("quantum", "neuromorphic"), strict=True):
        _, missing = _profile_status(name, kind)
        if missing:
            raise UserError(f"the reference backend cannot run here: {missing}")
    out = _report_folder(bundle_path, out, q_profile.name, n_profile.name)
    return q_profile, q_missing, n_profile, n_missing, out


def _report_folder(bundle_path: str | Path, out: str | Path | None, q: str, n: str) -> Path:
    """Where the port writes (created now, before the evaluation, so a bad --out fails fast)."""
    bundle = Path(bundle_path).resolve()
    if out is None:  # names become path components: each must be one name, never ../
        names = (bundle.name, "bundle name"), (q, "quantum profile name"), (n, "neuro profile name")
        for name, what in names:
            check_name(name, what)
    folder = Path(out) if out is not None else Path("ports") / bundle.name / f"{q}+{n}"
    resolved = folder.resolve()
    if resolved == bundle or bundle in resolved.parents:
        raise UserError(
            f"--out {folder} is inside the bundle {bundle_path}; a port never writes into its "
            "input: choose a folder outside it"
        )
    check_output_path(folder, folder=True, what="report folder")
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def _finetune(
    bundle: Any,
    ref: HybridPolicy,
    env: Any,
    dynamics: Any,
    seed: int,
    steps: int,
    progress: ProgressFn | None,
) -> tuple[Any, dict[str, Any]]:
    """Fit the network to the target's dynamics on separate calibration episodes.

    The reference policy is rolled out for CALIBRATION_EPISODES episodes whose environment
    seeds derive from ``seed + 7919`` — disjoint from the evaluation episodes on which agreement
    is measured (and from training's) — and its greedy decisions on those states are the labels.
    On the first episodes (the fit decisions): the refractory period, of those the target can
    execute (:func:`choose_refractory`: Loihi rounds it to whole steps), that keeps most
    decisions; then, with ``steps`` > 0, the spike-count margins, trained from there on the
    target's own integer dynamics for at most ``steps`` steps (:func:`margin_finetune`). The
    last VALIDATION_EPISODES are held out: the network
    that agrees best with the reference there is kept, the untuned one included (it wins a
    tie), so the fit cannot make the port worse on held-out calibration decisions.

    nengo-loihi's own users close the same gap by training with the chip's neuron model
    (``nengo_loihi.neurons.LoihiLIF`` in NengoDL; nengo-loihi issue #248); the twin is that
    model, integer for integer. Why the refractory choice is the fit's gain and no weight
    fine-tune measured beat its start on held-out decisions (the early stop,
    FINETUNE_PATIENCE): docs/results.md, "Why the fine-tune does not help"; what makes a
    Nengo-trained policy port is training it with a spike-count margin
    (``neuro.count_margin``).

    ``ref``: the bound reference, rewound to its state after binding (:func:`_rewind`), so its
    calibration rollouts are a fresh reference's; ``dynamics``: the target backend's.
    """
    _, cal_traces = _evaluate(
        ref, env, seed + 7919, CALIBRATION_EPISODES, progress, "calibration episodes"
    )
    n_fit = CALIBRATION_EPISODES - VALIDATION_EPISODES
    fit, val = _labelled(ref, cal_traces[:n_fit]), _labelled(ref, cal_traces[n_fit:])
    if progress is not None:
        progress("fit through the target's twin", 0, 1, {})
    start, refractory = choose_refractory(bundle.spec, *fit, dynamics)
    tuned, held_out = _margin_steps(start, fit, val, dynamics, seed, steps)
    if progress is not None:
        progress("fit through the target's twin", 1, 1, {})
    scores = {
        "untuned": _twin_agreement(bundle.spec, dynamics, *val),
        "refractory_chosen": held_out["start"],
        "fine_tuned": held_out["returned"],
    }
    kept = tuned if scores["fine_tuned"] > scores["untuned"] else bundle.spec
    info = {
        "through": dynamics.name,
        "calibration_episodes": CALIBRATION_EPISODES,
        "validation_episodes": VALIDATION_EPISODES,
        "calibration_seed": seed + 7919,
        "decisions": int(len(fit[0])),
        "validation_decisions": int(len(val[0])),
        "iterations": held_out["iterations"],
        "max_iterations": steps,
        "patience_checks": FINETUNE_PATIENCE,
        "refractory": {
            "fit_agreement": {f"{t * 1e3:g} ms": a for t, a in refractory.items()},
            "chosen_ms": float(start.tau_ref * 1e3),
            "kept_ms": float(kept.tau_ref * 1e3),
        },
        "validation_agreement": scores,
    }
    return replace(bundle, spec=kept), info


def _margin_steps(
    start: Any, fit: tuple, val: tuple, dynamics: Any, seed: int, steps: int
) -> tuple[Any, dict[str, float]]:
    """The fit's weight steps: the spec kept and its held-out scores.

    :func:`margin_finetune` from ``start`` for at most ``steps`` steps; with ``steps`` 0,
    ``start`` itself, scored on the held-out decisions.
    """
    if steps == 0:
        score = _twin_agreement(start, dynamics, *val)
        return start, {"start": score, "returned": score, "iterations": 0}
    held_out: dict[str, float] = {}
    tuned = margin_finetune(
        start,
        *fit,
        iters=steps,
        seed=seed,
        dynamics=dynamics,
        validation=val,
        patience=FINETUNE_PATIENCE,
        scores=held_out,
    )
    return tuned, held_out


def _finetune_lines(f: dict[str, Any]) -> list[str]:
    """The report's paragraph on fitting the network to the target before the port."""
    va, rf = f["validation_agreement"], f["refractory"]
    kept = "the fitted" if va["fine_tuned"] > va["untuned"] else "the untuned"
    tried = ", ".join(f"{k} {v:.3f}" for k, v in rf["fit_agreement"].items())
    return [
        f"Before the port the network was fitted to the target's dynamics ({f['through']}, "
        f"through its twin) on {f['calibration_episodes'] - f['validation_episodes']} "
        f"separate calibration episodes (environment seeds from {f['calibration_seed']}, "
        "disjoint from the evaluation episodes above), with the reference network's own "
        f"decisions as labels: the refractory period the chip executes (agreement on the "
        f"{f['decisions']} fit decisions: {tried}; {rf['chosen_ms']:g} ms chosen)"
        f"{_margin_clause(f)}. On "
        f"{f['validation_episodes']} more held-out calibration episodes the untuned network "
        f"agreed {va['untuned']:.3f}, at the chosen refractory period "
        f"{va['refractory_chosen']:.3f}{_after_steps(f)}; {kept} network was ported "
        f"(refractory period {rf['kept_ms']:g} ms). The agreement above is measured on the "
        "evaluation episodes, which the fit never saw.",
        "",
    ]


def _most_steps(f: dict[str, Any]) -> int:
    """The fit's weight steps at most (a report written before the cap was recorded: those run)."""
    return f.get("max_iterations", f["iterations"])


def _margin_clause(f: dict[str, Any]) -> str:
    """The report's words on the fit's weight steps: how many ran, or why none did."""
    if _most_steps(f) == 0:
        return (
            ", and no weight steps (`--finetune-steps 0`, the default: no fine-tune measured "
            "beat the untuned weights on held-out decisions)"
        )
    return f", then {f['iterations']} steps widening the output spike margins{_early_stop(f)}"


def _after_steps(f: dict[str, Any]) -> str:
    """The report's held-out score after the weight steps, when any ran."""
    if _most_steps(f) == 0:
        return ""
    va = f["validation_agreement"]
    return f", after the margin steps (their best held-out step, or none) {va['fine_tuned']:.3f}"


def _early_stop(f: dict[str, Any]) -> str:
    """The report's note on a fine-tune that stopped before its last iteration."""
    most = _most_steps(f)
    if f["iterations"] >= most:
        return ""
    checks = f.get("patience_checks")
    return (
        f" (of at most {most}: stopped after {checks} held-out checks in a row found no better"
        " weights)"
    )


def _labelled(ref: PortablePolicy, traces: list[dict]) -> tuple[np.ndarray, np.ndarray]:
    """Network inputs of the traces' decisions and the reference's greedy actions on them."""
    obs, z = _rows(traces)
    return ref.network_inputs(obs, z), _recorded_actions(ref, traces)


def _rows(traces: list[dict]) -> tuple[np.ndarray, np.ndarray]:
    """The traces' decision rows: observations ``[m, OBS_DIM]`` and plans ``[m]``."""
    obs = np.concatenate([t["obs"].reshape(-1, t["obs"].shape[-1]) for t in traces])
    return obs, np.concatenate([t["z"].reshape(-1) for t in traces])


def _recorded_actions(ref: PortablePolicy, traces: list[dict]) -> np.ndarray:
    """``ref.greedy_actions`` of the traces' rows, as the rollouts recorded them.

    Each step's network decision is the bound runner's on exactly those rows (a window from
    rest: the same answer when asked again), so a port reads it from the trace
    (``network_actions``) instead of running the network over every row a second time; a row
    the network did not decide in the rollout (-1: its backend failed) is asked now.
    """
    actions = np.concatenate([t["network_actions"].reshape(-1) for t in traces]).astype(np.int64)
    missing = actions < 0
    if missing.any():
        obs, z = _rows(traces)
        actions[missing] = ref.greedy_actions(obs[missing], z[missing])
    return actions


def _rewind(policy: HybridPolicy) -> Callable[[], None]:
    """A call that puts ``policy``'s random streams back where they are now.

    A bound policy's rollouts draw from two streams only: the planner's (plan sampling) and
    its quantum backend's (shot seeds and multinomial draws); its spiking runner decides from
    rest. Rewound to their state just after binding, the policy rolls out as a freshly bound
    one would, without building its backends again.
    """
    planner = policy.planner.rng.bit_generator.state
    backend = policy.qbackend
    stream = backend.rng_state()

    def rewind() -> None:
        policy.planner.rng.bit_generator.state = planner
        backend.set_rng_state(stream)

    return rewind


def _twin_agreement(spec: Any, dynamics: Any, x: np.ndarray, labels: np.ndarray) -> float:
    """Agreement of ``spec`` run on the target's twin with ``labels`` (held-out calibration)."""
    return greedy_agreement(SpikingQNetwork(spec, dynamics=dynamics), x, labels)


def _both_performances(
    ref_rows: list[dict], tgt_rows: list[dict], q_missing: Any, n_missing: Any
) -> dict[str, Any]:
    perf = {"reference": _performance(ref_rows), "target": _performance(tgt_rows)}
    # The halves that ran on the reference instead are not the target's: n/a.
    unmeasured = {"decision_latency_ms"} if (q_missing or n_missing) else set()
    if q_missing:
        unmeasured |= {"quantum_latency_ms"}
    if n_missing:
        unmeasured |= {"neuro_latency_ms", "energy_per_decision_j"}
    perf["target"].update(dict.fromkeys(unmeasured))
    return perf


def _checks(
    thresholds: PortThresholds, delta: float, agreement: float | None, deltas: dict, plan: Any
) -> tuple[dict[str, Any], float]:
    """The verdict's checks, and the violation-rate threshold used (default: the budget)."""
    max_viol = thresholds.max_violation_increase
    max_viol = delta if max_viol is None else max_viol
    viol = deltas["violation_rate"]["delta_mean"]
    checks: dict[str, Any] = {
        "action_agreement": {
            "value": agreement,
            "threshold": thresholds.min_action_agreement,
            "ok": None if agreement is None else agreement >= thresholds.min_action_agreement,
        },
        "violation_rate_increase": {
            "value": viol,
            "threshold": max_viol,
            "ok": None if viol is None else viol <= max_viol,
        },
    }
    if thresholds.max_plan_tvd is not None:
        checks["plan_tvd"] = {
            "value": None if plan is None else plan["tvd_mean"],
            "threshold": thresholds.max_plan_tvd,
            "ok": None if plan is None else plan["tvd_mean"] <= thresholds.max_plan_tvd,
        }
    return checks, max_viol


def _verdict(checks: dict[str, Any]) -> str:
    return "pass" if all(c["ok"] for c in checks.values()) else "fail"


def _write_report(out: Path, report: dict, digest: str) -> PortResult:
    """Write the report (JSON + Markdown) and the validation record, all under ``out``."""
    json_path = write_json_atomic(out / "port_report.json", report)
    md_path = write_bytes_atomic(out / "port_report.md", _markdown(report).encode("utf-8"))
    validation = PortValidation(
        bundle=report["bundle"],
        manifest_sha256=digest,
        quantum=report["target"]["quantum"],
        neuro=report["target"]["neuro"],
        verdict=report["verdict"],
        date=report["date"],
        episodes=report["episodes"],
        action_agreement=report["action_agreement"],
        report=str(json_path.resolve()),
    )
    write_json_atomic(out / "validation.json", validation.model_dump(mode="json"))
    return PortResult(
        report, json_path, md_path, report["verdict"], report["unavailable"], validation
    )


def _compare(
    bundle: Any,
    targets: tuple[str, str],
    missing: tuple[Any, Any],
    episodes: int,
    seed: int,
    fit_steps: int | None,
    progress: ProgressFn | None,
) -> dict[str, Any]:
    """Run the bundle on the reference and the target backends: what the report compares.

    One environment for every phase and two bound policies, the reference and the target, so
    each backend is built once: the calibration rollouts run on the reference rewound to its
    state just after binding (:func:`_rewind`), the target's neuromorphic backend gives the
    fit its dynamics and is then bound, and the reference's greedy actions are the ones its
    rollouts recorded (:func:`_recorded_actions`).
    """
    (quantum, neuro), (q_missing, n_missing) = targets, missing
    base = bundle.config
    rng = np.random.default_rng(seed)
    env = make_env(base)
    ref = tgt = None
    try:
        ref, _ = _bind(bundle, REFERENCE[0], _reference_profile(bundle), [])
        fresh = _rewind(ref)
        ref_rows, traces = _evaluate(ref, env, seed, episodes, progress, "reference episodes")
        obs, zs = _rows(traces)
        # The target's neuromorphic backend, built once: its dynamics for the fit, then bound.
        neuro_target = _reference_profile(bundle) if n_missing else neuromorphic.load_backend(neuro)
        finetune, tgt_bundle = None, bundle
        ref_actions = _recorded_actions(ref, traces)
        if not n_missing and fit_steps is not None:
            dynamics = neuro_target.dynamics()
            if dynamics.name != bundle.spec.dynamics:
                fresh()
                tgt_bundle, finetune = _finetune(
                    bundle, ref, env, dynamics, seed, fit_steps, progress
                )
        q_target = REFERENCE[0] if q_missing else quantum
        tgt, mitigation_note = _bind(tgt_bundle, q_target, neuro_target, base.quantum.mitigation)
        tgt_rows, _ = _evaluate(tgt, env, seed, episodes, progress, "target episodes")
        agreement = None
        if not n_missing:
            agreement = float(np.mean(ref_actions == tgt.greedy_actions(obs, zs)))
        plan = None
        if not q_missing:
            q = base.quantum
            plan = _plan_agreement(ref, tgt, traces, q.replan_every, q.shots, rng)
        whole = not (q_missing or n_missing)
        return {
            "neuro_profile_used": str(neuro_target.name if n_missing else neuro),
            "mitigation": {
                "setting": base.quantum.mitigation,
                "target": mitigation_note or tgt.mitigation_setting,
            },
            "decisions_compared": int(len(obs)),
            "margin_finetuned": finetune is not None,
            "calibration_episodes": CALIBRATION_EPISODES if finetune is not None else 0,
            "finetune": finetune,
            "action_agreement": agreement,
            "plan_agreement": plan,
            "deltas": _deltas(ref_rows, tgt_rows if whole else None, rng),
            "performance": _both_performances(ref_rows, tgt_rows, q_missing, n_missing),
            "compiled": {
                "reference": _compiled_info(ref),
                "target": None if q_missing else _compiled_info(tgt),
            },
        }
    finally:
        env.close()
        for policy in (ref, tgt):
            if policy is not None:
                policy.close()


def port_check(
    bundle_path: str | Path,
    quantum: str,
    neuro: str,
    *,
    episodes: int | None = None,
    seed: int | None = None,
    out: str | Path | None = None,
    thresholds: PortThresholds = PortThresholds(),
    quantize: bool = True,
    finetune_steps: int | None = None,
    progress: ProgressFn | None = None,
) -> PortResult:
    """Port a bundle onto ``quantum`` + ``neuro`` and compare with the reference backends.

    Args:
        bundle_path: A bundle folder (verified on load).
        quantum: Target quantum profile (name or TOML path).
        neuro: Target neuromorphic profile (name or TOML path).
        episodes: Evaluation episodes (default 3; at least 2 for a confidence interval).
        seed: Master seed of the evaluation episodes (default: the training run's).
        out: Report folder (default ``ports/<bundle name>/<quantum>+<neuro>`` in the working
            directory; never inside the bundle).
        thresholds: The verdict's thresholds.
        quantize: When the target executes other dynamics than the bundle's network was
            trained for, fit it through the target's twin first (see :func:`_finetune`).
        finetune_steps: The fit's weight steps at most (default
            :data:`DEFAULT_FINETUNE_STEPS`, 0: the refractory choice alone).
        progress: Called at the start and after each step of each phase (:data:`ProgressFn`).

    What could not be measured reads None (``n/a``), never the reference's figure: with the
    quantum target missing, the plan agreement and the target's quantum latency; with the
    neuromorphic one missing, the action agreement and the target's spiking latency and
    energy; with either missing, the episode deltas and the decision latency (the episodes
    ran with the reference in that half).
    """
    bundle = load_bundle(bundle_path)
    digest = manifest_digest(bundle_path)
    episodes, steps = _counts(episodes, finetune_steps)
    seed = bundle.config.seed if seed is None else int(seed)
    q_profile, q_missing, n_profile, n_missing, out = _port_folder(bundle_path, quantum, neuro, out)
    unavailable = [m for m in (q_missing, n_missing) if m]
    found = _compare(
        bundle,
        (quantum, neuro),
        (q_missing, n_missing),
        episodes,
        seed,
        steps if quantize else None,
        progress,
    )
    checks, max_viol = _checks(
        thresholds,
        bundle.config.safety.delta,
        found["action_agreement"],
        found["deltas"],
        found["plan_agreement"],
    )
    verdict = "incomplete" if unavailable else _verdict(checks)
    report = {
        "bundle": str(Path(bundle_path).resolve()),
        "date": utc_now(),
        "reference": {"quantum": REFERENCE[0], "neuro": _reference_name(bundle)},
        "target": {
            "quantum": q_profile.name,
            "neuro": n_profile.name,
            "neuro_profile_used": found.pop("neuro_profile_used"),
        },
        "unavailable": unavailable,
        "mitigation": found.pop("mitigation"),
        "episodes": episodes,
        "seed": seed,
        "replan_every": bundle.config.quantum.replan_every,
        **found,
        "thresholds": {**asdict(thresholds), "max_violation_increase": max_viol},
        "checks": checks,
        "verdict": verdict,
    }
    return _write_report(out, report, digest)


def _counts(episodes: int | None, finetune_steps: int | None) -> tuple[int, int]:
    """:func:`port_check`'s episodes and fit steps, defaults filled in and checked."""
    episodes = 3 if episodes is None else int(episodes)
    if episodes < 1:
        raise UserError("--episodes must be >= 1")
    steps = DEFAULT_FINETUNE_STEPS if finetune_steps is None else int(finetune_steps)
    if not 0 <= steps <= MAX_FINETUNE_STEPS:
        raise UserError(f"--finetune-steps must be in 0..{MAX_FINETUNE_STEPS}")
    return episodes, steps


_PERFORMANCE = (
    "decision_latency_ms",
    "quantum_latency_ms",
    "neuro_latency_ms",
    "energy_per_decision_j",
)


def _performance(rows: list[dict]) -> dict[str, float | None]:
    """Mean latency per decision (and per planning call) and modelled energy of one side."""
    return {k: _mean(rows, k) for k in _PERFORMANCE}


def _deltas(ref_rows: list[dict], tgt_rows: list[dict] | None, rng: Any) -> dict[str, Any]:
    """Target minus reference per episode (paired by seed), with bootstrap CIs.

    ``tgt_rows`` None: the target did not run whole, so every target figure is None.
    """
    deltas = {}
    for key in ("return", "coverage", "violation_rate"):
        r = np.array([row[key] for row in ref_rows])
        entry: dict[str, Any] = {"reference_mean": float(r.mean()), "reference": r.tolist()}
        if tgt_rows is None:
            entry.update(target_mean=None, delta_mean=None, ci95=[None, None], target=None)
        else:
            t = np.array([row[key] for row in tgt_rows])
            lo, hi = bootstrap_ci(t - r, rng)
            entry.update(
                target_mean=float(t.mean()),
                delta_mean=float((t - r).mean()),
                ci95=[lo, hi],
                target=t.tolist(),
            )
        deltas[key] = entry
    return deltas


def _fmt(v: Any, spec: str = ".4g") -> str:
    return "n/a" if v is None else format(v, spec)


def _markdown(r: dict[str, Any]) -> str:
    t, ref = r["target"], r["reference"]
    lines = [
        f"# Port report: {t['quantum']} + {t['neuro']}",
        "",
        f"Bundle `{r['bundle']}`, {r['episodes']} evaluation episodes (seed {r['seed']}), "
        f"reference {ref['quantum']} + {ref['neuro']}. **Verdict: {r['verdict']}**",
        "",
    ]
    for why in r["unavailable"]:
        lines += [f"> Not measured: {why}", ""]
    lines += ["| check | value | threshold | ok |", "| --- | --- | --- | --- |"]
    for name, c in r["checks"].items():
        lines.append(
            f"| {name} | {_fmt(c['value'])} | {_fmt(c['threshold'])} | "
            f"{'n/a' if c['ok'] is None else ('yes' if c['ok'] else 'no')} |"
        )
    lines += [
        "",
        f"Action agreement over {r['decisions_compared']} recorded decisions: "
        f"{_fmt(r['action_agreement'])}.",
        "",
    ]
    if r.get("margin_finetuned"):
        lines += _finetune_lines(r["finetune"])
    p = r["plan_agreement"]
    if p:
        lines += [
            f"Plan agreement over {p['decisions']} plan decisions at {p['shots']} shots: "
            f"TVD mean {p['tvd_mean']:.3f} (median {p['tvd_median']:.3f}, p90 "
            f"{p['tvd_p90']:.3f}); shot noise alone gives {p['shot_noise_tvd_mean']:.3f}.",
            "",
        ]
    lines += ["| metric | reference | target | delta | 95% CI |", "| --- | --- | --- | --- | --- |"]
    for k, d in r["deltas"].items():
        lo, hi = d["ci95"]
        lines.append(
            f"| {k} | {d['reference_mean']:.4g} | {_fmt(d['target_mean'])} | "
            f"{_fmt(d['delta_mean'], '+.4g')} | [{_fmt(lo, '+.3g')}, {_fmt(hi, '+.3g')}] |"
        )
    lines += ["", "| per decision | reference | target |", "| --- | --- | --- |"]
    for k in r["performance"]["reference"]:
        unit = " (modelled, 45 nm)" if k.startswith("energy") else ""
        lines.append(
            f"| {k}{unit} | {_fmt(r['performance']['reference'][k])} | "
            f"{_fmt(r['performance']['target'][k])} |"
        )
    k = r.get("replan_every", 1)
    lines += [
        "",
        f"`quantum_latency_ms` is per planning call; the planner runs every {k} steps, so the "
        f"decision latency (every step) carries it once in {k} steps and can be below it.",
    ]
    c = r["compiled"]["target"]
    if c is not None:
        lines += [
            "",
            f"Target circuit: layout {c['layout']}, depth {c['depth']}, "
            f"{c['two_qubit_gates']} two-qubit gates.",
        ]
    return "\n".join(lines) + "\n"


def remedy(check: str, quantum: str, neuro: str, bundle: str | Path) -> str:
    """What to try when check ``check`` of a port onto ``quantum`` + ``neuro`` failed."""
    if check == "action_agreement":
        return (
            f"retrain with [neuro] count_margin = 4 and count_margin_weight = 0.3 (decisions the "
            f"target's rounding cannot flip: 0.953-0.983 agreement on loihi-emu over 10 demo "
            f"seeds, at a return cost not yet shown small), or fit {neuro}'s mapping to this "
            f"policy with qnm-hw "
            f"calibrate --neuro {neuro} --bundle {bundle} --out R.json and name R.json as its "
            f"profile's calibration"
        )
    if check == "plan_tvd":
        return (
            f"calibrate the quantum target (qnm-hw calibrate --quantum {quantum} --out R.json) "
            f'and name R.json as its profile\'s calibration, so mitigation = "auto" corrects '
            f"its readout"
        )
    return (
        "the policy's safety changed on the target: fix the action agreement first, and give "
        "more --episodes (the interval at 3 episodes is wide)"
    )
