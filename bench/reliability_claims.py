"""Issue 34's reliability claims judged by the fair-instrument protocol (revision 5).

Reads ``[reliability]`` and the families that name this script (``judged_by``) in
``bench/results/protocol/fair-instrument.toml``, and one or more comparison folders made by
``qnm-hw compare ... --first-seed 1000 --seeds 24 --out DIR`` (each row read from the first
folder holding it, as :mod:`bench.fair_analysis` reads them). Every reported run of a row a family
needs is evaluated by ``qnm-hw robustness`` at the protocol's conditions on its final
checkpoint (``--evaluate``; into ``RUN/evaluations/reliability/``, resumable: an evaluation of
the same conditions, episodes and ablation is kept), the control ``hybrid@no-fusion`` as the
hybrid's own checkpoints with ``--ablate fusion`` (``RUN/evaluations/reliability-no-fusion/``).

Per seed, from each evaluation: the nominal return; under each condition C the violation
rate (``violation_rate@C``), its rise over nominal (``violation_rate_rise@C``), the return drop
(``return_drop@C``: nominal minus perturbed) and Policy Deviation (``policy_deviation@C``),
each the mean over the evaluation episodes. The tests and Holm are
:mod:`bench.fair_analysis`'s (paired by seed, exact Wilcoxon, t-interval, TOST), one family at
a time:

* ``reliability-safety``: the hybrid against MAPPO and MADDPG on the violation rate under each
  condition; beside it (its own Holm) against ``mappo+shield``, which decides the attribution;
* ``reliability-snn-vs-dqn``: VDN+SNN against its dense twin on the return drop; the nominal
  returns' TOST (the planner family's return margin) says whether it is at equal nominal
  return;
* ``graceful-degradation``: the hybrid against ``hybrid@no-fusion`` on the return drop;
* ``learning-curves``: VDN+DQN against VDN+SNN on the convergence episode and the late
  variance of the greedy-evaluation curve (:mod:`bench.learning_curves`, ``--fraction 0.9
  --last 50``), read off the runs themselves (no evaluation needed).

Writes ``bench/results/fair/reliability.{json,md}`` with the protocol's sha256.

Usage: ``python -m bench.reliability_claims DIR [DIR ...] [--evaluate] [--out OUT] [--first-seed
K --seeds N]`` (default seeds: the protocol's reported ones).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from bench import learning_curves
from bench.fair_analysis import (
    OUT,
    PROTOCOL,
    _json_safe,
    a_better,
    adjust,
    compare_pair,
    difference_verdict,
    load_protocol,
    protocol_arguments,
    reported_seeds,
    seeds_of_arguments,
)
from qnm_hw.core.atomic import read_regular, write_bytes_atomic, write_json_atomic
from qnm_hw.core.errors import FileFormatError, UserError
from qnm_hw.core.parsing import loads_json
from qnm_hw.core.provenance import library_versions, source_commit
from qnm_hw.evaluation.compare.tasks import MAX_ROBUSTNESS_BYTES, is_finished
from qnm_hw.evaluation.robustness.runner import robustness
from qnm_hw.runs.driver import load_run_config

#: Where a run's reliability evaluation goes (and with an ablation, that suffix).
EVAL_DIR = "evaluations/reliability"
#: A control row: the trained row it is evaluated from, and the ablation it is evaluated with.
CONTROLS: dict[str, tuple[str, tuple[str, ...]]] = {"hybrid@no-fusion": ("hybrid", ("fusion",))}
#: The attribution control of the safety family (reported beside it, its own Holm).
SHIELDED = "mappo+shield"
#: The learning-curve family's reading of a curve (its protocol text).
FRACTION, LAST = 0.9, 50


def source(row: str) -> tuple[str, tuple[str, ...]]:
    """``(the trained row, the evaluation-time ablation)`` a row's values come from."""
    return CONTROLS.get(row, (row, ()))


def _folders(folders: str | Path | list[str | Path]) -> list[Path]:
    """One comparison folder or several, as paths."""
    return [Path(folders)] if isinstance(folders, str | Path) else [Path(f) for f in folders]


def run_dir(folders: str | Path | list[str | Path], row: str, seed: int) -> Path:
    """Where ``row``'s run of ``seed`` lies: in the first folder holding the row's runs (as
    :mod:`bench.fair_analysis` reads them), else where the first folder would hold it."""
    paths = _folders(folders)
    holder = next((f for f in paths if (f / "runs" / row).is_dir()), paths[0])
    return holder / "runs" / row / f"seed-{seed}"


def evaluation_dir(run_dir: Path, ablate: tuple[str, ...]) -> Path:
    """The folder of a run's reliability evaluation (one per ablation)."""
    return run_dir / (EVAL_DIR + "".join(f"-no-{a}" for a in ablate))


def saved_evaluation(
    folder: Path, conditions: list[str], episodes: int, ablate: tuple[str, ...]
) -> dict[str, Any] | None:
    """The ``robustness.json`` in ``folder`` if it is of exactly these conditions, else None."""
    path = folder / "robustness.json"
    if not path.is_file():
        return None
    try:
        saved = loads_json(read_regular(path, MAX_ROBUSTNESS_BYTES, "robustness file"), str(path))
    except FileFormatError:
        return None
    same = (saved.get("specs"), saved.get("episodes"), saved.get("ablate", []))
    return saved if same == (conditions, episodes, list(ablate)) else None


def needed_rows(families: list[dict[str, Any]]) -> list[str]:
    """Every row the robustness families compare, their attribution control included."""
    rows = [
        r for fam in families if "conditions" in fam for pair in fam["comparisons"] for r in pair
    ]
    if any(f["id"] == "reliability-safety" for f in families):
        rows.append(SHIELDED)
    return list(dict.fromkeys(rows))


def evaluate_missing(
    folders: Path | list[Path],
    rows: list[str],
    seeds: list[int],
    conditions: list[str],
    episodes: int,
) -> list[str]:
    """Evaluate every finished run of ``rows`` lacking its evaluation; the folders written."""
    done = []
    for row in rows:
        trained, ablate = source(row)
        for k in seeds:
            run = run_dir(folders, trained, k)
            if not run.is_dir():
                continue
            total = load_run_config(run).train.episodes
            target = evaluation_dir(run, ablate)
            if not is_finished(run, total) or saved_evaluation(
                target, conditions, episodes, ablate
            ):
                continue
            robustness(run, conditions, episodes=episodes, out=target, ablate=ablate)
            done.append(str(target))
    return done


def seed_values(saved: dict[str, Any]) -> dict[str, float]:
    """One evaluation's per-seed values (means over its episodes; NaN where not ``ok``)."""

    def mean(rows: list[dict[str, float]], key: str) -> float:
        vals = [r[key] for r in rows if key in r]
        return float(np.mean(vals)) if vals else math.nan

    nominal = saved["nominal"]["episodes"]
    ret, vio = mean(nominal, "return"), mean(nominal, "violation_rate")
    out = {"return@nominal": ret, "violation_rate@nominal": vio}
    for sweep in saved["sweeps"]:
        for c in sweep["conditions"]:
            rows = c.get("episodes") if c["status"] == "ok" else None
            label = c["label"]
            r = mean(rows, "return") if rows else math.nan
            v = mean(rows, "violation_rate") if rows else math.nan
            out[f"violation_rate@{label}"] = v
            out[f"violation_rate_rise@{label}"] = v - vio
            out[f"return_drop@{label}"] = ret - r
            out[f"policy_deviation@{label}"] = mean(rows, "policy_deviation") if rows else math.nan
    return out


def read_values(
    folders: Path | list[Path],
    rows: list[str],
    seeds: list[int],
    conditions: list[str],
    episodes: int,
) -> dict[str, dict[str, np.ndarray]]:
    """``{row: {value: [per seed]}}`` (NaN for a seed without its evaluation); rows with none
    are left out."""
    values: dict[str, dict[str, np.ndarray]] = {}
    for row in rows:
        trained, ablate = source(row)
        per_seed = []
        for k in seeds:
            target = evaluation_dir(run_dir(folders, trained, k), ablate)
            saved = saved_evaluation(target, conditions, episodes, ablate)
            per_seed.append(seed_values(saved) if saved else {})
        keys = sorted({key for s in per_seed for key in s})
        if keys:
            values[row] = {key: np.array([s.get(key, math.nan) for s in per_seed]) for key in keys}
    return values


def curve_values(folders: Path | list[Path], rows: list[str], seeds: list[int]) -> dict[str, Any]:
    """``{row: {"speed": [per seed], "stability": [per seed]}}`` from the runs' curves (NaN for
    a seed whose run is missing or unfinished, or whose final return is not positive)."""
    values: dict[str, Any] = {}
    for row in rows:
        got = []
        for k in seeds:
            try:
                v = learning_curves.seed_values(run_dir(folders, row, k), FRACTION, LAST)
            except UserError:
                v = {"convergence_episode": math.nan, "stability_variance": math.nan}
            got.append((v["convergence_episode"], v["stability_variance"]))
        arr = np.array(got, dtype=np.float64).reshape(len(seeds), 2)
        if np.isfinite(arr).any():
            values[row] = {"speed": arr[:, 0], "stability": arr[:, 1]}
    return values


# -- the families -------------------------------------------------------------------------------
def family_tests(fam: dict[str, Any], values: dict[str, Any], metric: str) -> list[dict]:
    """Every (comparison, condition) test of ``fam`` on ``metric@condition``, Holm-adjusted."""
    tests = [
        compare_pair(values, a, b, f"{metric}@{c}")
        for a, b in fam["comparisons"]
        for c in fam["conditions"]
    ]
    adjust(tests)
    return tests


def safety_family(fam: dict[str, Any], values: dict[str, Any]) -> dict[str, Any]:
    """The hybrid's perturbed violation rate against MAPPO's and MADDPG's; the attribution."""
    tests = family_tests(fam, values, "violation_rate")
    verdict = difference_verdict(fam, tests)
    beside = [
        compare_pair(values, "hybrid", SHIELDED, f"violation_rate@{c}") for c in fam["conditions"]
    ]
    adjust(beside)
    shown = all(
        t["status"] == "tested" and t["p_holm"] < fam["alpha"] and a_better(t) for t in beside
    )
    if verdict["verdict"] == "supported" and not shown:
        verdict = {
            "verdict": "supported (the shield any policy can wear)",
            "why": verdict["why"] + f"; not lower than {SHIELDED} on every condition at Holm "
            f"p < {fam['alpha']}, so not credited to the hybrid's modules",
        }
    return {"tests": tests, "attribution": beside, **verdict}


def snn_dqn_family(fam: dict[str, Any], values: dict[str, Any], margin: float) -> dict[str, Any]:
    """VDN+SNN's return drop against its dense twin's; whether at equal nominal return."""
    tests = family_tests(fam, values, "return_drop")
    verdict = difference_verdict(fam, tests)
    (a, b) = fam["comparisons"][0]
    nominal = compare_pair(values, a, b, "return@nominal", margin=margin)
    if nominal["status"] == "tested" and nominal["tost"]["p"] >= fam["alpha"]:
        verdict["why"] += (
            f"; at unequal nominal return (difference {nominal['mean_diff']:+.3g}, TOST p "
            f"{nominal['tost']['p']:.3g} at margin {margin:g})"
        )
    return {"tests": tests, "nominal": nominal, **verdict}


def degradation_family(fam: dict[str, Any], values: dict[str, Any]) -> dict[str, Any]:
    """The hybrid's return drop against the same checkpoints without fusion and failover."""
    tests = family_tests(fam, values, "return_drop")
    return {"tests": tests, **difference_verdict(fam, tests)}


def curves_family(fam: dict[str, Any], values: dict[str, Any]) -> dict[str, Any]:
    """The dense twin's convergence episode and late variance against VDN+SNN's."""
    a, b = fam["comparisons"][0]
    speed, steady = tests = [compare_pair(values, a, b, m) for m in ("speed", "stability")]
    adjust(tests)
    if any(t["status"] != "tested" for t in tests):
        gaps = "; ".join(
            f"{t['metric']}: {', '.join(t['missing'])}" for t in tests if "missing" in t
        )
        return {"tests": tests, "verdict": "inconclusive", "why": "not run: " + gaps}
    alpha = fam["alpha"]
    sig = {t["metric"]: t["p_holm"] < alpha for t in tests}
    faster, steadier = (
        (sig["speed"] and speed["mean_diff"] < 0),
        (sig["stability"] and steady["mean_diff"] > 0),
    )
    against = (sig["speed"] and speed["mean_diff"] > 0) or (
        sig["stability"] and steady["mean_diff"] < 0
    )
    halves = (
        f"{a} {'faster' if faster else 'not shown faster'} (Holm p {speed['p_holm']:.3g}); "
        f"{b} {'steadier' if steadier else 'not shown steadier'} (Holm p {steady['p_holm']:.3g})"
    )
    verdict = "supported" if faster and steadier else "refuted" if against else "inconclusive"
    return {"tests": tests, "verdict": verdict, "why": halves}


def judge(fam: dict[str, Any], values: dict[str, Any], margin: float) -> dict[str, Any]:
    """One family's tests and verdict."""
    head = {k: fam[k] for k in ("id", "claim", "alpha", "conditions") if k in fam}
    if fam["id"] == "learning-curves":
        return {**head, **curves_family(fam, values)}
    if fam["id"] == "reliability-safety":
        return {**head, **safety_family(fam, values)}
    if fam["id"] == "reliability-snn-vs-dqn":
        return {**head, **snn_dqn_family(fam, values, margin)}
    return {**head, **degradation_family(fam, values)}


def analyse(
    folder: str | Path | list[str | Path],
    *,
    protocol_path: str | Path = PROTOCOL,
    out: str | Path = OUT,
    seeds: list[int] | None = None,
    evaluate: bool = False,
) -> dict[str, Any]:
    """The reliability families on comparison folders; writes ``reliability.{json,md}``.

    ``folder``: one comparison folder or several (each row read from the first holding it).
    """
    protocol, sha = load_protocol(protocol_path)
    wanted = reported_seeds(protocol)
    seeds = wanted if seeds is None else list(seeds)
    conditions = protocol["reliability"]["conditions"]
    episodes = protocol["eval_episodes"]
    mine = [f for f in protocol["family"] if "reliability_claims" in f.get("judged_by", "")]
    rows = needed_rows(mine)
    folders = _folders(folder)
    written = evaluate_missing(folders, rows, seeds, conditions, episodes) if evaluate else []
    values = read_values(folders, rows, seeds, conditions, episodes)
    curved = [r for f in mine if f["id"] == "learning-curves" for r in f["comparisons"][0]]
    curves = curve_values(folders, curved, seeds)
    margin = next(f for f in protocol["family"] if f["id"] == "planner")["margin"]["return"]
    result = {
        "protocol": str(protocol_path),
        "protocol_sha256": sha,
        "seeds": seeds,
        "seeds_are_the_protocols": seeds == wanted,
        "folder": ", ".join(str(f) for f in folders),
        "conditions": conditions,
        "episodes": episodes,
        "evaluated_now": written,
        "rows_found": sorted(values),
        "rows_missing": [r for r in rows if r not in values],
        "families": [
            judge(f, curves if f["id"] == "learning-curves" else values, margin) for f in mine
        ],
        "provenance": {**source_commit(), "library_versions": library_versions()},
    }
    Path(out).mkdir(parents=True, exist_ok=True)
    write_json_atomic(Path(out) / "reliability.json", _json_safe(result))
    write_bytes_atomic(Path(out) / "reliability.md", markdown(result).encode("utf-8"))
    return result


# -- the report ---------------------------------------------------------------------------------
def _g(v: Any) -> str:
    return "n/a" if v is None or not math.isfinite(v) else f"{v:.4g}"


def _line(t: dict[str, Any]) -> str:
    if t["status"] != "tested":
        return f"| {t['a']} | {t['b']} | {t['metric']} | not run ({', '.join(t['missing'])}) |||||"
    lo, hi = t["ci95"]
    return (
        f"| {t['a']} | {t['b']} | {t['metric']} | {t['n']} | {_g(t['mean_a'])} | "
        f"{_g(t['mean_b'])} | {_g(t['mean_diff'])} [{_g(lo)}, {_g(hi)}] | "
        f"{_g(t['p'])} / {_g(t.get('p_holm'))} |"
    )


def markdown(result: dict[str, Any]) -> str:
    """``reliability.md``: per family its tests (and controls) and its verdict."""
    lines = [
        "# Reliability claims (issue 34; fair-instrument protocol, revision 5)",
        "",
        f"Protocol `{result['protocol']}`, sha256 `{result['protocol_sha256']}`. Folder "
        f"`{result['folder']}`, seeds {result['seeds'][0]}-{result['seeds'][-1]} "
        f"({len(result['seeds'])}"
        + (
            ")."
            if result["seeds_are_the_protocols"]
            else ", not the protocol's reported seeds: these verdicts govern nothing)."
        ),  # fmt: skip
        f"Conditions {', '.join(result['conditions'])}, {result['episodes']} episodes each "
        "(`qnm-hw robustness` on each run's final checkpoint). Rows missing: "
        f"{', '.join(result['rows_missing']) or 'none'}.",
        "",
    ]
    head = "| A | B | metric | n | mean A | mean B | A - B [95% CI] | p / Holm p |"
    for fam in result["families"]:
        lines += [f"## {fam['id']}: {fam['verdict']}", "", fam["claim"] + ".", "", fam["why"], ""]
        lines += [head, "|---|---|---|---|---|---|---|---|"]
        lines += [_line(t) for t in fam["tests"]]
        extra = fam.get("attribution", []) + ([fam["nominal"]] if "nominal" in fam else [])
        if extra:
            lines += ["", "Beside the family (not in its Holm):", "", head]
            lines += ["|---|---|---|---|---|---|---|---|", *(_line(t) for t in extra)]
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    """``python -m bench.reliability_claims DIR [DIR ...]``."""
    ap = protocol_arguments(__doc__.splitlines()[0], nargs="+")
    ap.add_argument("--evaluate", action="store_true", help="evaluate the runs that lack it")
    args = ap.parse_args(argv)
    for folder in args.folders:
        if not (folder / "runs").is_dir():
            ap.error(f"{folder} is not a comparison folder (no runs/): give compare's --out")
    seeds = seeds_of_arguments(args.protocol, args.first_seed, args.seeds)
    res = analyse(
        args.folders, protocol_path=args.protocol, out=args.out, seeds=seeds,
        evaluate=args.evaluate,
    )  # fmt: skip
    for fam in res["families"]:
        print(f"{fam['id']}: {fam['verdict']} ({fam['why']})")


if __name__ == "__main__":
    main()
