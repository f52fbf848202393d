"""The fair-instrument protocol applied to a comparison's per-seed results (issue 33, item 6).

Reads the protocol (``bench/results/protocol/fair-instrument.toml``) and one or more comparison
folders made by ``qnm-hw compare ... --first-seed 1000 --seeds 24 --out DIR``, and applies the
protocol as written there, family by family:

* per family its own comparisons only; paired over seeds (row A's seed k against row B's);
* difference: the exact two-sided Wilcoxon signed-rank test, zero differences dropped, its null
  distribution enumerated over the signs of the (mid)ranks (:func:`wilcoxon_exact`, exact with
  ties too); equivalence: TOST, two one-sided paired t-tests at the family's margins, p the
  larger (:func:`tost`); Holm within the family, never across families;
* beside every test the 95% paired t-interval of the mean difference;
* the verdict rules of each family (``supported`` / ``refuted`` / ``inconclusive``; the
  constrained-RL headline says which rows keep delta on every seed and tests the returns of
  those rows against the hybrid);
* provenance: the analysis commit and versions, per row the commits, config hashes and whether
  any run was trained on another commit (``(other commit: SHA)`` in every table).

Per-seed values: the comparison's ``compare.json`` (``values``: return, violation rate, SND, ...
of the protocol's evaluation episodes), and from each run directory what compare does not keep:
``kl_change`` (mean KL of the last 10 training episodes minus the first 10), ``spike_entropy``
and ``decided_neuro`` (the protocol's training-world evaluation, the quantities the untrained
control is measured on too), ``spike_entropy_training`` (the last 10 training episodes: the
level of the spike-entropy family) and ``violation_after_80`` (greedy evaluations after episode
80: the level of the violations family). ``hybrid@untrained`` is the hybrid's control
(:func:`untrained_values`). A row or value that is missing makes its tests ``not run`` and its
family inconclusive, saying what is missing.

Writes ``bench/results/fair/verdicts.{json,md}`` with the protocol file's sha256.

Usage: ``python -m bench.fair_analysis DIR [DIR ...] [--out OUT] [--first-seed K --seeds N]``
(default seeds: the protocol's reported ones).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from bench.common import RESULTS
from bench.fair_untrained import UNTRAINED_FILE, evaluate_controls
from qnm_hw.core.atomic import write_bytes_atomic, write_json_atomic
from qnm_hw.core.provenance import config_sha256, library_versions, source_commit
from qnm_hw.env.layout import N_ACTIONS
from qnm_hw.evaluation.compare.runner import (
    METRICS,
    as_float,
    comparison_provenance,
    read_rows,
    run_metrics,
)
from qnm_hw.evaluation.compare.tasks import PROTOCOL_FILES
from qnm_hw.runs.driver import load_run_config, read_provenance

PROTOCOL = RESULTS / "protocol" / "fair-instrument.toml"
OUT = RESULTS / "fair"
WINDOW = 10  # training episodes at each end of a curve
AFTER = 80  # "after ~80 episodes"
HIGH = 0.75  # spike entropy "high": this fraction of log2(groups)
UNTRAINED = "hybrid@untrained"
#: Metrics where lower is better (the direction a difference is read in).
LOWER_BETTER = {
    "violation_rate",
    "violation_rate_unseen",
    "kl_change",
    "violation_after_80",
    "return_drop",
    "violation_rate_rise",
}


# -- statistics -------------------------------------------------------------------------------
def wilcoxon_exact(d: np.ndarray) -> dict[str, Any]:
    """Exact two-sided Wilcoxon signed-rank test of paired differences ``d``.

    Zero differences dropped (Wilcoxon's treatment, not Pratt's). The null distribution of
    W+ (the sum of the positive differences' ranks, midranks for ties) is enumerated over
    the 2^n sign patterns by dynamic programming on doubled ranks, so p is exact with ties
    too; p = min(1, 2 min(P(W+ <= w), P(W+ >= w))). No nonzero difference: p = 1.
    """
    d = np.asarray(d, dtype=np.float64)
    d = d[np.isfinite(d)]
    nz = d[d != 0]
    n = len(nz)
    if n == 0:
        return {"n": len(d), "n_nonzero": 0, "w_plus": 0.0, "p": 1.0}
    ranks2 = np.rint(2 * stats.rankdata(np.abs(nz))).astype(int)  # midranks, doubled
    counts = np.zeros(int(ranks2.sum()) + 1)
    counts[0] = 1.0
    for r in ranks2:
        counts[r:] = counts[r:] + counts[: len(counts) - r].copy()
    probs = counts / counts.sum()
    w2 = int(ranks2[nz > 0].sum())
    p = min(1.0, 2.0 * min(probs[: w2 + 1].sum(), probs[w2:].sum()))
    return {"n": len(d), "n_nonzero": n, "w_plus": w2 / 2.0, "p": float(p)}


def t_interval(d: np.ndarray, level: float = 0.95) -> list[float]:
    """Two-sided ``level`` t-interval of the mean of ``d`` (NaN bounds under 2 values)."""
    d = np.asarray(d, dtype=np.float64)
    d = d[np.isfinite(d)]
    if len(d) < 2:
        return [math.nan, math.nan]
    h = stats.t.ppf(0.5 + level / 2, len(d) - 1) * d.std(ddof=1) / math.sqrt(len(d))
    return [float(d.mean() - h), float(d.mean() + h)]


def tost(d: np.ndarray, margin: float) -> dict[str, Any]:
    """TOST (Schuirmann 1987): H0 |mean d| >= margin, two one-sided paired t-tests.

    p is the larger of the two one-sided p-values; differences all equal (SD 0) give p = 0
    when inside the margins, 1 otherwise.
    """
    d = np.asarray(d, dtype=np.float64)
    d = d[np.isfinite(d)]
    n = len(d)
    if n < 2:
        return {"n": n, "margin": margin, "p": 1.0, "p_lower": 1.0, "p_upper": 1.0}
    mean, se = float(d.mean()), float(d.std(ddof=1) / math.sqrt(n))
    if se == 0.0:
        inside = -margin < mean < margin
        p_low = p_up = 0.0 if inside else 1.0
    else:
        p_low = float(stats.t.sf((mean + margin) / se, n - 1))  # H0: mean <= -margin
        p_up = float(stats.t.cdf((mean - margin) / se, n - 1))  # H0: mean >= +margin
    return {"n": n, "margin": margin, "p": max(p_low, p_up), "p_lower": p_low, "p_upper": p_up}


def holm(p: list[float]) -> list[float]:
    """Holm-Bonferroni adjusted p-values, in the order given."""
    order = np.argsort(p)
    out, running = [0.0] * len(p), 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (len(p) - rank) * p[i]))
        out[i] = running
    return out


def paired(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a - b`` over the seeds where both are finite (paired by seed)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    keep = np.isfinite(a) & np.isfinite(b)
    return a[keep] - b[keep]


# -- per-seed values --------------------------------------------------------------------------
def load_protocol(path: str | Path = PROTOCOL) -> tuple[dict[str, Any], str]:
    """The protocol table and the sha256 of its file's bytes."""
    raw = Path(path).read_bytes()
    return tomllib.loads(raw.decode("utf-8")), hashlib.sha256(raw).hexdigest()


def reported_seeds(protocol: dict[str, Any]) -> list[int]:
    """The protocol's reported seeds."""
    s = protocol["seeds"]
    return list(range(s["reported_first"], s["reported_first"] + s["reported_count"]))


def seeds_of_arguments(
    protocol_path: str | Path, first: int | None, count: int | None
) -> list[int] | None:
    """``--first-seed`` / ``--seeds`` as a seed list (the protocol's for the one not given);
    None when neither is given (the protocol's reported seeds)."""
    if first is None and count is None:
        return None
    seeds = load_protocol(protocol_path)[0]["seeds"]
    first = seeds["reported_first"] if first is None else first
    count = seeds["reported_count"] if count is None else count
    return list(range(first, first + count))


def protocol_rows(protocol: dict[str, Any]) -> list[str]:
    """Every row a family compares, in the order they first appear (the control included)."""
    rows: list[str] = []
    for fam in protocol["family"]:
        if "judged_by" in fam:  # its rows are read by that script
            continue
        for pair in fam.get("comparisons", []):
            rows += pair
    rows += protocol["rows"]["run"]
    return [r for r in dict.fromkeys(rows) if r != UNTRAINED]


def _column_mean(rows: list[dict[str, str]], column: str) -> float:
    vals = np.array([as_float(r.get(column)) for r in rows])
    vals = vals[np.isfinite(vals)]
    return float(vals.mean()) if len(vals) else math.nan


def _rows_or_empty(path: Path) -> list[dict[str, str]]:
    return read_rows(path) if path.is_file() else []


def run_extras(run_dir: Path) -> dict[str, float]:
    """What the protocol reads from a run beyond compare's metrics (NaN where absent)."""
    metrics = _rows_or_empty(run_dir / "metrics.csv")
    kl = [as_float(r.get("kl")) for r in metrics]
    kl = [v for v in kl if np.isfinite(v)]
    ent = [as_float(r.get("spike_entropy")) for r in metrics]
    ent = [v for v in ent if np.isfinite(v)]  # NaN while the prior demonstrates
    evals = _rows_or_empty(run_dir / "eval.csv")
    late = [r for r in evals if as_float(r.get("after_episode")) > AFTER]
    protocol = _rows_or_empty(run_dir / PROTOCOL_FILES["eval"])
    return {
        "kl_change": float(np.mean(kl[-WINDOW:]) - np.mean(kl[:WINDOW])) if kl else math.nan,
        "spike_entropy_training": float(np.mean(ent[-WINDOW:])) if ent else math.nan,
        "violation_after_80": _column_mean(late, "violation_rate"),
        "spike_entropy": _column_mean(protocol, "spike_entropy"),
        "decided_neuro": _column_mean(protocol, "decided_neuro"),
    }


def _compare_json(folder: Path) -> dict[str, Any] | None:
    path = folder / "compare.json"
    return json.loads(path.read_text("utf-8")) if path.is_file() else None


def row_values(folder: Path, row: str, seeds: list[int]) -> dict[str, np.ndarray]:
    """``values[metric]`` over ``seeds`` (NaN where a run is missing): compare.json's numbers,
    a run's own protocol files where compare.json lacks it, and :func:`run_extras`."""
    cmp = _compare_json(folder)
    known = cmp["values"].get(row) if cmp else None
    first = cmp.get("first_seed", 0) if cmp else 0
    per_seed = []
    for k in seeds:
        run_dir = folder / "runs" / row / f"seed-{k}"
        vals = {m.key: math.nan for m in METRICS}
        i = k - first
        if known is not None and 0 <= i < cmp["seeds"]:
            vals = {m: math.nan if v[i] is None else float(v[i]) for m, v in known.items()}
        elif (run_dir / PROTOCOL_FILES["eval"]).is_file():
            vals = run_metrics(run_dir)
        per_seed.append({**vals, **run_extras(run_dir)})
    keys = list(dict.fromkeys(k for d in per_seed for k in d))
    return {key: np.array([d.get(key, math.nan) for d in per_seed]) for key in keys}


def untrained_values(folder: Path, seeds: list[int]) -> dict[str, np.ndarray]:
    """``hybrid@untrained``: each hybrid seed's initial network evaluated by the protocol.

    Read from ``runs/hybrid/seed-K/evaluations/untrained.csv``
    (:func:`bench.fair_untrained.evaluate_untrained` writes it); NaN where absent.
    """
    cols = ("return", "violation_rate", "spike_entropy", "decided_neuro", "snd")
    out = {c: [] for c in cols}
    for k in seeds:
        rows = _rows_or_empty(folder / "runs" / "hybrid" / f"seed-{k}" / UNTRAINED_FILE)
        for c in cols:
            out[c].append(_column_mean(rows, c) if rows else math.nan)
    return {c: np.array(v) for c, v in out.items()}


def read_values(
    folders: list[Path], rows: list[str], seeds: list[int]
) -> tuple[dict[str, dict[str, np.ndarray]], dict[str, Path]]:
    """Per row its values (:func:`row_values`) from the first folder that holds the row."""
    values, where = {}, {}
    for row in rows:
        folder = next((f for f in folders if (f / "runs" / row).is_dir()), None)
        if folder is not None:
            values[row], where[row] = row_values(folder, row, seeds), folder
    if "hybrid" in where:
        untrained = untrained_values(where["hybrid"], seeds)
        if any(np.isfinite(v).any() for v in untrained.values()):
            values[UNTRAINED], where[UNTRAINED] = untrained, where["hybrid"]
    return values, where


# -- tests of a family ------------------------------------------------------------------------
def compare_pair(
    values: dict[str, dict[str, np.ndarray]],
    a: str,
    b: str,
    metric: str,
    margin: float | None = None,
) -> dict[str, Any]:
    """Row ``a`` against row ``b`` on ``metric``, paired by seed: Wilcoxon, t-interval, TOST."""
    base: dict[str, Any] = {"a": a, "b": b, "metric": metric}
    x, y = values.get(a, {}).get(metric), values.get(b, {}).get(metric)
    missing = [r for r, v in ((a, x), (b, y)) if v is None or not np.isfinite(v).any()]
    if missing:
        return {**base, "status": "not run", "missing": missing}
    d = paired(x, y)
    if len(d) == 0:
        return {**base, "status": "not run", "missing": ["no seed with both values"]}
    w = wilcoxon_exact(d)
    res = {
        **base,
        "status": "tested",
        "n": int(len(d)),
        "mean_a": float(np.nanmean(x)),
        "mean_b": float(np.nanmean(y)),
        "mean_diff": float(d.mean()),
        "ci95": t_interval(d),
        "w_plus": w["w_plus"],
        "n_nonzero": w["n_nonzero"],
        "p": w["p"],
    }
    if margin is not None:
        res["tost"] = tost(d, margin)
    return res


def adjust(tests: list[dict[str, Any]], key: str = "p", out: str = "p_holm") -> None:
    """Holm over the family's tested comparisons (``test[key]`` -> ``test[out]``), in place."""
    done = [t for t in tests if t["status"] == "tested"]
    ps = [t[key] if key == "p" else t["tost"]["p"] for t in done]
    for t, p in zip(done, holm(ps), strict=True):
        if key == "p":
            t[out] = p
        else:
            t["tost"][out] = p


def a_better(t: dict[str, Any]) -> bool:
    """Whether row ``a`` is the better one of a tested comparison (by its metric's direction)."""
    lower = t["metric"].split("@")[0] in LOWER_BETTER  # "METRIC@CONDITION" as METRIC
    return t["mean_diff"] < 0 if lower else t["mean_diff"] > 0


def _not_run(tests: list[dict[str, Any]]) -> str | None:
    gaps = [f"{t['a']} vs {t['b']} ({', '.join(t['missing'])})" for t in tests if "missing" in t]
    gaps = list(dict.fromkeys(gaps))  # a comparison tested under several conditions: once
    return "not run: " + "; ".join(gaps) if gaps else None


def level_bounds(v: np.ndarray) -> tuple[float, float]:
    """One-sided 95% lower and upper t-bounds of the mean of ``v`` (NaN under 2 values)."""
    v = np.asarray(v, dtype=np.float64)
    v = v[np.isfinite(v)]
    if len(v) < 2:
        return math.nan, math.nan
    h = stats.t.ppf(0.95, len(v) - 1) * v.std(ddof=1) / math.sqrt(len(v))
    return float(v.mean() - h), float(v.mean() + h)


def every_seed(v: np.ndarray | None, ok: Any) -> bool | None:
    """Whether ``ok(value)`` holds on every seed (None: no values, or a seed missing)."""
    if v is None or not len(v) or not np.isfinite(v).all():
        return None
    return bool(all(ok(x) for x in v))


# -- verdicts, one rule per family kind -------------------------------------------------------
def difference_verdict(fam: dict[str, Any], tests: list[dict[str, Any]]) -> dict[str, Any]:
    """Supported: A better than every B at Holm p < alpha; refuted: any B better at Holm p <
    alpha; otherwise inconclusive (also while a comparison is not run)."""
    gap = _not_run(tests)
    if gap:
        return {"verdict": "inconclusive", "why": gap}
    alpha = fam["alpha"]
    sig = [t for t in tests if t["p_holm"] < alpha]
    against = [t for t in sig if not a_better(t)]
    if fam["id"] == "extras":
        t = tests[0]
        way = "higher" if t["mean_diff"] > 0 else "lower"
        return {"verdict": "reported", "why": f"{t['a']} {way} than {t['b']} by "
                f"{t['mean_diff']:+.3g}, Holm p {t['p_holm']:.3g}"}  # fmt: skip
    if against:
        names = ", ".join(f"{t['b']} (Holm p {t['p_holm']:.3g})" for t in against)
        return {"verdict": "refuted", "why": f"better than {tests[0]['a']}: {names}"}
    if len(sig) == len(tests):
        return {"verdict": "supported", "why": f"better than all {len(tests)} at Holm p < {alpha}"}
    weak = ", ".join(f"{t['b']} (Holm p {t['p_holm']:.3g})" for t in tests if t not in sig)
    return {"verdict": "inconclusive", "why": f"not shown at Holm p < {alpha} against {weak}"}


def violations_verdict(
    fam: dict[str, Any], tests: list[dict[str, Any]], values: dict[str, Any], delta: float
) -> dict[str, Any]:
    """The level (one-sided 95% t-bounds of the post-80 rate against delta) and who it is
    credited to: learning only if the hybrid is below random+shield at Holm p < alpha."""
    late = values.get("hybrid", {}).get("violation_after_80")
    if late is None or not np.isfinite(late).any():
        return {"verdict": "inconclusive", "why": "not run: hybrid"}
    low, high = level_bounds(late)
    level = {"per_seed": late.tolist(), "lower95": low, "upper95": high, "delta": delta}
    if low > delta:
        return {"verdict": "refuted", "level": level, "why": f"lower bound {low:.4g} > delta"}
    if not high <= delta:
        return {"verdict": "inconclusive", "level": level, "why": f"upper bound {high:.4g}"}
    vs_random = next(t for t in tests if t["b"] == "random+shield")
    learned = vs_random["status"] == "tested" and vs_random["p_holm"] < fam["alpha"]
    learned = learned and a_better(vs_random)
    who = "learning" if learned else "the shield"
    why = f"upper bound {high:.4g} <= delta {delta}; credited to {who}"
    return {"verdict": "supported", "attribution": who, "level": level, "why": why}


def kl_verdict(fam: dict[str, Any], tests: list[dict[str, Any]], values: dict[str, Any]):
    """Supported: the hybrid's fall (t-interval) below 0 and larger than with KL weight 0."""
    t = tests[0]
    if t["status"] != "tested":
        return {"verdict": "inconclusive", "why": _not_run(tests)}
    own = values["hybrid"]["kl_change"]
    ci = t_interval(own)
    larger = t["p_holm"] < fam["alpha"] and t["mean_diff"] < 0
    if ci[1] < 0 and larger:
        return {"verdict": "supported", "hybrid_ci95": ci, "why": "falls, more than the control"}
    if ci[0] > 0:
        return {"verdict": "refuted", "hybrid_ci95": ci, "why": "the interval is above 0"}
    why = "the regulariser, not learning" if ci[1] < 0 else "the interval contains 0"
    return {"verdict": "inconclusive", "hybrid_ci95": ci, "why": why}


def control_verdict(
    fam: dict[str, Any], tests: list[dict[str, Any]], values: dict[str, Any], level: float
) -> dict[str, Any]:
    """Spike entropy / who decided: the level on every seed, against the untrained control."""
    t = tests[0]
    own_key = "spike_entropy_training" if fam["id"] == "spike-entropy" else fam["metric"]
    own = every_seed(values.get("hybrid", {}).get(own_key), lambda v: v >= level)
    ctl = every_seed(values.get(UNTRAINED, {}).get(fam["metric"]), lambda v: v >= level)
    info = {"level": level, "hybrid_meets": own, "untrained_meets": ctl}
    if t["status"] != "tested" or own is None:
        return {"verdict": "inconclusive", **info, "why": _not_run(tests) or "seeds missing"}
    if not own:
        return {"verdict": "inconclusive", **info, "why": "level missed on some seed"}
    if ctl:
        return {"verdict": "inconclusive", **info, "why": "met by the untrained control too"}
    sig = t["p_holm"] < fam["alpha"]
    if fam["id"] == "spike-entropy":
        ok = not (sig and t["mean_diff"] < 0)  # not below the untrained network
    else:
        ok = sig and t["mean_diff"] > 0  # above the untrained network
    why = "level met, and the control does not explain it" if ok else "not above the control"
    return {"verdict": "supported" if ok else "inconclusive", **info, "why": why}


def constrained_family(fam: dict[str, Any], values: dict[str, Any]) -> dict[str, Any]:
    """The headline: which rows keep delta on every seed (training world; unseen beside), then
    the return of each delta-keeping row against the hybrid (Wilcoxon, Holm over those rows)."""
    delta = fam["delta"]
    keeps = {}
    for row, v in values.items():
        if row == UNTRAINED:  # a control, not a row of the comparison
            continue
        keeps[row] = {
            "training": every_seed(v.get("violation_rate"), lambda x: x <= delta),
            "unseen": every_seed(v.get("violation_rate_unseen"), lambda x: x <= delta),
            "max_violation_rate": float(np.nanmax(v["violation_rate"]))
            if np.isfinite(v.get("violation_rate", np.array([np.nan]))).any()
            else None,
        }
    kept = [r for r, k in keeps.items() if k["training"]]
    tests = [compare_pair(values, "hybrid", r, "return") for r in kept if r != "hybrid"]
    adjust(tests)
    for t in tests:
        sig = t["status"] == "tested" and t["p_holm"] < fam["alpha"]
        t["verdict"] = (
            ("hybrid higher" if a_better(t) else "hybrid lower") if sig else "no difference shown"
        )
    why = f"rows keeping delta = {delta} on every seed: {', '.join(kept) or 'none'}"
    return {"keeps": keeps, "kept": kept, "tests": tests, "verdict": "reported", "why": why}


def equivalence_family(fam: dict[str, Any], values: dict[str, Any]) -> dict[str, Any]:
    """TOST at the margins and Wilcoxon, each Holm over the family's (comparison, metric) tests."""
    tests = [
        compare_pair(values, a, b, m, margin=fam["margin"][m])
        for a, b in fam["comparisons"]
        for m in fam["metrics"]
    ]
    adjust(tests)
    adjust(tests, key="tost")
    alpha = fam["alpha"]
    for t in tests:
        if t["status"] != "tested":
            t["verdict"] = "not run"
        elif t["tost"]["p_holm"] < alpha:
            t["verdict"] = "equivalent"
        elif t["p_holm"] < alpha:
            t["verdict"] = f"differs ({t['a']} {'higher' if t['mean_diff'] > 0 else 'lower'})"
        else:
            t["verdict"] = "inconclusive"
    kinds = {t["verdict"].split(" ")[0] for t in tests}
    if "not" in kinds:
        verdict, why = "inconclusive", _not_run(tests)
    elif kinds == {"equivalent"}:
        verdict, why = "supported", "equivalent within the margins on every test ('adds nothing')"
    elif "differs" in kinds:
        verdict, why = "supported", "a difference shown ('adds something'): see the tests"
    else:
        verdict, why = "inconclusive", "neither equivalence nor difference shown on every test"
    return {"tests": tests, "verdict": verdict, "why": why}


def judge_family(fam: dict[str, Any], values: dict[str, Any], delta: float) -> dict[str, Any]:
    """One family's tests (Holm within it) and verdict, by its kind and id."""
    out = {k: fam[k] for k in ("id", "claim", "kind") if k in fam}
    out["alpha"] = fam.get("alpha")
    if fam["kind"] == "model":
        return {**out, "verdict": "not judged here", "why": "a deterministic model: " + fam["rule"]}
    if "judged_by" in fam:  # read off robustness evaluations or learning curves, not compare
        return {**out, "verdict": "not judged here", "why": "judged by " + fam["judged_by"]}
    if fam["kind"] == "budget":
        return {**out, **constrained_family(fam, values)}
    if fam["kind"] == "equivalence":
        return {**out, **equivalence_family(fam, values)}
    tests = [compare_pair(values, a, b, fam["metric"]) for a, b in fam["comparisons"]]
    adjust(tests)
    if fam["id"] == "violations":
        verdict = violations_verdict(fam, tests, values, delta)
    elif fam["id"] == "kl":
        verdict = kl_verdict(fam, tests, values)
    elif fam["id"] == "spike-entropy":
        verdict = control_verdict(fam, tests, values, HIGH * math.log2(N_ACTIONS))
    elif fam["id"] == "who-decided":
        verdict = control_verdict(fam, tests, values, 0.80)
    else:
        verdict = difference_verdict(fam, tests)
    return {**out, "metric": fam["metric"], "tests": tests, **verdict}


# -- provenance, the whole analysis, its report -----------------------------------------------
def provenance(where: dict[str, Path], seeds: list[int]) -> dict[str, Any]:
    """The analysis's commit and versions; per row its commits, config hashes and the flag."""
    rows: dict[str, Any] = {}
    for row, folder in where.items():
        if row == UNTRAINED:
            continue
        rec = comparison_provenance(folder, [row], seeds)["rows"][row]
        dirs = {k: folder / "runs" / row / f"seed-{k}" for k in seeds}
        runs = {k: read_provenance(d) for k, d in dirs.items()}
        per_seed = {str(k): r["sessions"][0]["config_sha256"] for k, r in runs.items() if r}
        shared = sorted({_config_but_seed(d) for k, d in dirs.items() if runs[k]})
        rows[row] = {
            **rec,
            "folder": str(folder),
            "config_sha256": per_seed,
            "config_sha256_but_seed": shared,
            "mixed_configs": len(shared) > 1,
        }
    here = {**source_commit(), "library_versions": library_versions()}
    return {"analysis": here, "rows": rows}


def _config_but_seed(run_dir: Path) -> str:
    """sha256 of a run's resolved config without ``out`` and ``seed``: one per row, or the
    row's runs differ in more than their seed."""
    table = load_run_config(run_dir).model_dump(mode="json")
    return config_sha256({k: v for k, v in table.items() if k != "seed"})


def row_label(row: str, prov: dict[str, Any]) -> str:
    """``row``, with ``(other commit: SHA)`` where any of its runs was made on another commit."""
    p = prov["rows"].get(row)
    if not p or not p["other_commit"]:
        return row
    here = prov["analysis"]["commit"]
    others = dict.fromkeys(c for c in p["trained_on"] + p["resumed_on"] if c != here)
    shas = ", ".join(c[:7] for c in others) or "none recorded"
    return f"{row} (other commit: {shas})"


def analyse_protocol(
    folders: list[str | Path],
    *,
    protocol_path: str | Path = PROTOCOL,
    out: str | Path = OUT,
    seeds: list[int] | None = None,
    untrained: bool = False,
) -> dict[str, Any]:
    """Every family of the protocol on the comparisons in ``folders``; writes verdicts.{json,md}.

    Args:
        folders: Comparison folders (``qnm-hw compare --out``); a row is read from the first
            folder that holds it.
        protocol_path: The protocol TOML.
        out: Folder of ``verdicts.json`` and ``verdicts.md``.
        seeds: The paired seeds (default: the protocol's reported ones; another set is
            recorded as such, and the report says its verdicts do not govern anything).
        untrained: First evaluate the ``hybrid@untrained`` control of every finished hybrid
            run that lacks it (:func:`bench.fair_untrained.evaluate_controls`).
    """
    protocol, sha = load_protocol(protocol_path)
    wanted = reported_seeds(protocol)
    seeds = wanted if seeds is None else list(seeds)
    if untrained:
        for folder in folders:
            evaluate_controls(folder, seeds, protocol["eval_episodes"])
    values, where = read_values([Path(f) for f in folders], protocol_rows(protocol), seeds)
    delta = next(f["delta"] for f in protocol["family"] if f["kind"] == "budget")
    families = [judge_family(f, values, delta) for f in protocol["family"]]
    result = {
        "protocol": str(protocol_path),
        "protocol_sha256": sha,
        "seeds": seeds,
        "seeds_are_the_protocols": seeds == wanted,
        "folders": [str(f) for f in folders],
        "rows_found": sorted(values),
        "rows_missing": [r for r in protocol_rows(protocol) if r not in values],
        "families": families,
        "provenance": provenance(where, seeds),
    }
    Path(out).mkdir(parents=True, exist_ok=True)
    write_json_atomic(Path(out) / "verdicts.json", _json_safe(result))
    write_bytes_atomic(Path(out) / "verdicts.md", markdown(result).encode("utf-8"))
    return result


def _json_safe(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_safe(v) for v in obj]
    return obj


def _g(v: Any) -> str:
    return "n/a" if v is None or not math.isfinite(v) else f"{v:.4g}"


def _test_line(t: dict[str, Any], prov: dict[str, Any]) -> str:
    a, b = row_label(t["a"], prov), row_label(t["b"], prov)
    if t["status"] != "tested":
        return f"| {a} | {b} | {t['metric']} | not run ({', '.join(t['missing'])}) | | | | |"
    tost_p = _g(t["tost"].get("p_holm")) if "tost" in t else ""
    lo, hi = t["ci95"]
    return (
        f"| {a} | {b} | {t['metric']} | {t['n']} | {_g(t['mean_diff'])} [{_g(lo)}, {_g(hi)}] "
        f"| {_g(t['p'])} / {_g(t['p_holm'])} | {tost_p} | {t.get('verdict', '')} |"
    )


def markdown(result: dict[str, Any]) -> str:
    """``verdicts.md``: per family its tests and verdict; the provenance."""
    prov = result["provenance"]
    lines = [
        "# Fair-instrument verdicts (issue 33)",
        "",
        f"Protocol `{result['protocol']}`, sha256 `{result['protocol_sha256']}`. Seeds "
        f"{result['seeds'][0]}-{result['seeds'][-1]} ({len(result['seeds'])})"
        + (
            "."
            if result["seeds_are_the_protocols"]
            else ": NOT the protocol's reported seeds; these verdicts govern nothing."
        ),  # fmt: skip
        f"Rows missing: {', '.join(result['rows_missing']) or 'none'}.",
        f"Analysis at commit {prov['analysis']['commit'] or 'unknown'}"
        + (" (tracked files modified)." if prov["analysis"]["commit_dirty"] else "."),
        "",
        "Tests: exact two-sided Wilcoxon signed-rank (zeros dropped), Holm within the family; "
        "TOST by two one-sided paired t-tests; [95% paired t-interval].",
        "",
    ]
    for fam in result["families"]:
        lines += [f"## {fam['id']}: {fam['claim']}", ""]
        lines += [f"**Verdict: {fam['verdict']}**" + (f" ({fam['why']})" if fam.get("why") else "")]
        if fam.get("attribution"):
            lines[-1] += f"; attributed to {fam['attribution']}"
        lines.append("")
        if fam.get("keeps"):
            lines += ["| row | keeps delta (training) | unseen | max rate |", "|---|---|---|---|"]
            lines += [
                f"| {row_label(r, prov)} | {k['training']} | {k['unseen']} | "
                f"{_g(k['max_violation_rate'])} |"
                for r, k in fam["keeps"].items()
            ] + [""]
        if fam.get("tests"):
            lines += [
                "| A | B | metric | n | A - B [95% CI] | p / Holm | TOST Holm | verdict |",
                "|---|---|---|---|---|---|---|---|",
            ]
            lines += [_test_line(t, prov) for t in fam["tests"]] + [""]
    return "\n".join(lines) + "\n"


def protocol_arguments(description: str, nargs: str | None = None) -> argparse.ArgumentParser:
    """The arguments of a script that judges a protocol on comparison folders: the folder(s)
    (``folders``), ``--out``, ``--protocol``, ``--first-seed``, ``--seeds``."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("folders", nargs=nargs, type=Path)
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--protocol", type=Path, default=PROTOCOL)
    ap.add_argument("--first-seed", type=int, default=None)
    ap.add_argument("--seeds", type=int, default=None)
    return ap


def main(argv: list[str] | None = None) -> None:
    """``python -m bench.fair_analysis DIR [DIR ...]``."""
    ap = protocol_arguments(__doc__.splitlines()[0], nargs="+")
    ap.add_argument("--untrained", action="store_true", help="evaluate hybrid@untrained first")
    args = ap.parse_args(argv)
    seeds = seeds_of_arguments(args.protocol, args.first_seed, args.seeds)
    res = analyse_protocol(
        args.folders, protocol_path=args.protocol, out=args.out, seeds=seeds,
        untrained=args.untrained,
    )  # fmt: skip
    for fam in res["families"]:
        print(f"{fam['id']}: {fam['verdict']}" + (f" ({fam['why']})" if fam.get("why") else ""))


if __name__ == "__main__":
    main()
