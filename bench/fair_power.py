"""The seed count of the fair-instrument protocol, from the variances already measured (issue 33).

Reads the protocol (``bench/results/protocol/fair-instrument.toml``: families, alphas, effect
sizes, equivalence margins) and the committed per-seed results (the 10-seed paper comparison and
the 5-seed paper-preset ablations); for every test of every family it takes the paired SD of the
per-seed differences (row A's seed k minus row B's seed k) and finds the seeds a test needs for
the protocol's power at the family's Bonferroni level alpha / m (Holm's first step: Holm rejects
at least what Bonferroni does):

* difference tests (Wilcoxon signed-rank): the paired t-test's n from the noncentral t, divided
  by Wilcoxon's asymptotic relative efficiency 3/pi (Lehmann), and at least the n whose exact
  smallest two-sided p, 2 / 2^n, reaches alpha / m;
* equivalence tests (TOST): the paired t machinery at the margin with true difference 0,
  power ~ 2 T_{n-1}(margin / se - t_{1-alpha/m, n-1}) - 1.

A row with no measured values takes a stated proxy (:data:`PROXIES`); a metric with values for
one row only (KL change, spike entropy) takes sqrt(2) times that row's SD (independent pairs of
equal variance); otherwise the largest paired SD measured for the metric among learned rows.

    python -m bench.fair_power            # writes bench/results/protocol/power.{json,md}
"""

from __future__ import annotations

import argparse
import json
import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from bench.common import RESULTS
from qnm_hw.core.atomic import write_bytes_atomic, write_json_atomic

PROTOCOL = RESULTS / "protocol" / "fair-instrument.toml"
CLAIMS = RESULTS / "paper-compare" / "claims.json"
#: Rows that do not exist yet, measured through the row that is closest to them today.
PROXIES = {
    "hybrid~split": "hybrid",
    "hybrid~split+planner": "hybrid~planner",
    "hybrid~split+uniform-plans": "hybrid~uniform-plans",
    "hybrid~demos": "hybrid~lagrangian",
}
#: Pairs whose closest measured pair is not given by :data:`PROXIES` row by row.
PAIR_PROXIES = {
    ("hybrid~split", "hybrid"): ("hybrid", "hybrid~planner"),
    ("hybrid", "qmix+shield"): ("hybrid", "qmix"),
    ("hybrid", "mappo+shield"): ("hybrid", "mappo"),
    ("hybrid", "random+shield"): ("hybrid", "random"),
}
#: Per-seed values of one row only (claims.json): metric -> (claim key, path inside it).
ONE_ROW = {"kl_change": ("kl_falls", ()), "spike_entropy": ("spike_entropy_high", ("change",))}
LEARNED = ("hybrid", "mappo", "mappo-lag", "qmix", "qmix-lag", "vdn-snn", "maddpg")
WILCOXON_ARE = 3.0 / math.pi
MAX_N = 200


def load_values(sources: list[str], root: Path) -> dict[str, dict[str, list[float]]]:
    """Row -> metric -> per-seed values, from every source (the first source wins a row)."""
    out: dict[str, dict[str, list[float]]] = {}
    for src in sources:
        for row, metrics in json.loads((root / src).read_text())["values"].items():
            out.setdefault(row, metrics)
    return out


def paired_sd(values: dict, a: str, b: str, metric: str) -> tuple[float, str] | None:
    """SD of ``a - b`` over the seeds both have, and where it came from; None if unmeasured."""
    a2, b2 = PAIR_PROXIES.get((a, b), (PROXIES.get(a, a), PROXIES.get(b, b)))
    if a2 == b2 or metric not in values.get(a2, {}) or metric not in values.get(b2, {}):
        return None
    x, y = values[a2][metric], values[b2][metric]
    k = min(len(x), len(y))
    d = np.asarray(x[:k]) - np.asarray(y[:k])
    return float(d.std(ddof=1)), f"{a2} - {b2}, {k} seeds"


def fallback_sd(values: dict, metric: str, claims: dict) -> tuple[float, str] | None:
    """The SD used where a comparison has no measured pair (see the module docstring)."""
    if metric in ONE_ROW:
        key, path = ONE_ROW[metric]
        node = claims[key]
        for p in path:
            node = node[p]
        sd = float(np.std(node["per_seed"], ddof=1)) * math.sqrt(2.0)
        return sd, f"sqrt(2) x SD of the hybrid's per-seed {metric} ({len(node['per_seed'])} seeds)"
    sds = [s for a in LEARNED for b in LEARNED if a < b and (s := paired_sd(values, a, b, metric))]
    if not sds:
        return None
    sd, src = max(sds)
    return sd, f"largest measured learned-row paired SD ({src})"


def t_power(n: int, sd: float, effect: float, alpha: float) -> float:
    """Power of the two-sided paired t-test with n pairs at true mean difference ``effect``.

    The far tail ``P(T < -crit)`` is below 1e-6 wherever scipy's noncentral t returns nan for
    it (large noncentrality), so it is taken as 0 there.
    """
    df, nc = n - 1, effect / sd * math.sqrt(n)
    crit = stats.t.ppf(1 - alpha / 2, df)
    far = stats.nct.cdf(-crit, df, nc)
    return float(stats.nct.sf(crit, df, nc) + (0.0 if math.isnan(far) else far))


def tost_power(n: int, sd: float, margin: float, alpha: float) -> float:
    """Power of TOST (paired t) with n pairs at true difference 0 and margins +-``margin``."""
    df, se = n - 1, sd / math.sqrt(n)
    return max(0.0, float(2 * stats.t.cdf(margin / se - stats.t.ppf(1 - alpha, df), df) - 1))


def seeds_needed(power_fn: Any, target: float) -> int | None:
    """The smallest n in [3, MAX_N] with ``power_fn(n) >= target``; None if none is."""
    return next((n for n in range(3, MAX_N + 1) if power_fn(n) >= target), None)


def wilcoxon_floor(alpha: float) -> int:
    """The smallest n whose exact two-sided Wilcoxon p can reach alpha: 2 / 2^n <= alpha."""
    return math.ceil(math.log2(2.0 / alpha))


def plan_test(fam: dict, a: str, b: str, metric: str, ctx: dict) -> dict[str, Any]:
    """One test's SD, its source and the seeds it needs at the family's Bonferroni level."""
    # A family judged under several robustness conditions tests each comparison under each.
    m = (
        len(fam["comparisons"])
        * len(fam.get("metrics", [metric]))
        * len(fam.get("conditions", [0]))
    )
    level = fam["alpha"] / m
    found = paired_sd(ctx["values"], a, b, metric) or fallback_sd(
        ctx["values"], metric, ctx["claims"]
    )
    row: dict[str, Any] = {"a": a, "b": b, "metric": metric, "level": level}
    if found is None:
        return {**row, "test": fam["kind"], "sd": None, "sd_source": "not measured", "n": None}
    sd = max(found[0], 1e-12)
    row.update(sd=sd, sd_source=found[1])
    if fam["kind"] == "equivalence":
        margin = fam["margin"][metric]
        n = seeds_needed(lambda k: tost_power(k, sd, margin, level), ctx["target"])
        at_n = tost_power(ctx["n"], sd, margin, level)
        row.update(test="TOST", margin=margin, n=n, power_at_reported=at_n)
    else:
        effect = fam["effect"]
        n_t = seeds_needed(lambda k: t_power(k, sd, effect, level), ctx["target"])
        n = None if n_t is None else max(math.ceil(n_t / WILCOXON_ARE), wilcoxon_floor(level))
        n_eff = ctx["n"] * WILCOXON_ARE  # the t-test's n that the Wilcoxon's n is worth
        row.update(
            test="Wilcoxon",
            effect=effect,
            n_t=n_t,
            n=n,
            power_at_reported=t_power(max(3, math.floor(n_eff)), sd, effect, level),
            mde_at_reported=detectable(sd, math.floor(n_eff), level, ctx["target"]),
        )
    return row


def detectable(sd: float, n: int, alpha: float, target: float) -> float:
    """The smallest true difference the paired t-test detects with ``target`` power at n."""
    lo, hi = 0.0, 50.0 * sd
    for _ in range(60):
        mid = (lo + hi) / 2
        lo, hi = (lo, mid) if t_power(n, sd, mid, alpha) >= target else (mid, hi)
    return hi


def plan(protocol: dict, root: Path) -> dict[str, Any]:
    """Every tested family's per-test seed needs, and the largest."""
    p = protocol["power"]
    ctx = {
        "values": load_values(p["sources"], root),
        "claims": json.loads(CLAIMS.read_text()),
        "target": p["target"],
        "n": protocol["seeds"]["reported_count"],
    }
    families = []
    for fam in protocol["family"]:
        if "comparisons" not in fam:
            continue
        metrics = fam.get("metrics", [fam.get("metric")])
        tests = [plan_test(fam, a, b, m, ctx) for a, b in fam["comparisons"] for m in metrics]
        families.append({"id": fam["id"], "alpha": fam["alpha"], "tests": tests})
    needs = [t["n"] for f in families for t in f["tests"] if t["n"] is not None]
    return {
        "target_power": p["target"],
        "method": p["method"],
        "families": families,
        "largest_need": max(needs),
        "protocol_reported_count": protocol["seeds"]["reported_count"],
    }


def _g(x: float | None) -> str:
    return "-" if x is None else f"{x:.4g}"


def markdown(result: dict[str, Any]) -> str:
    """The plan as a table, one line per test."""
    lines = [
        "# Seeds needed: the fair-instrument power calculation",
        "",
        f"Target power {result['target_power']}; {result['method']}.",
        "",
        "| family | test | A - B | metric | paired SD (source) | effect / margin | level | seeds "
        f"needed | power at {result['protocol_reported_count']} | detectable at "
        f"{result['protocol_reported_count']} |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for fam in result["families"]:
        for t in fam["tests"]:
            size = t.get("effect", t.get("margin"))
            lines.append(
                f"| {fam['id']} | {t['test']} | {t['a']} - {t['b']} | {t['metric']} | "
                f"{_g(t['sd'])} ({t['sd_source']}) | {size} | {t['level']:.4g} | {t['n']} | "
                f"{_g(t.get('power_at_reported'))} | {_g(t.get('mde_at_reported'))} |"
            )
    lines += [
        "",
        f"Largest need: {result['largest_need']} seeds; the protocol reports "
        f"{result['protocol_reported_count']}.",
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Write ``power.json`` and ``power.md`` beside the protocol."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--protocol", type=Path, default=PROTOCOL)
    ap.add_argument("--out", type=Path, default=PROTOCOL.parent)
    args = ap.parse_args(argv)
    protocol = tomllib.loads(args.protocol.read_text())
    result = plan(protocol, RESULTS.parent.parent)
    args.out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(args.out / "power.json", result)
    write_bytes_atomic(args.out / "power.md", markdown(result).encode())
    print(markdown(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
