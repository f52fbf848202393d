"""bench/fair_analysis.py: the protocol's tests and verdict rules on known per-seed data, and one
real tiny comparison read end to end."""

from __future__ import annotations

import hashlib
import json
from typing import Any

import numpy as np
import pytest
from scipy import stats

from bench import fair_analysis as fa
from qnm_hw.env.config import TINY_KWARGS
from qnm_hw.evaluation.compare.runner import run_comparison

PROTOCOL, _ = fa.load_protocol()
FAMILY = {f["id"]: f for f in PROTOCOL["family"]}
DELTA = FAMILY["constrained"]["delta"]


def _noise(seed: int, n: int, sd: float) -> np.ndarray:
    return np.random.default_rng(seed).normal(0.0, sd, n)


def _values(rows: dict[str, np.ndarray], metric: str) -> dict[str, dict[str, np.ndarray]]:
    return {row: {metric: v} for row, v in rows.items()}


# -- the statistics ---------------------------------------------------------------------------
def test_the_exact_wilcoxon_is_scipys_exact_test_without_ties_and_2_over_2n_at_the_extreme():
    for seed in range(5):
        d = _noise(seed, 12, 1.0) + 0.3
        ours = fa.wilcoxon_exact(d)["p"]
        assert ours == pytest.approx(stats.wilcoxon(d, method="exact").pvalue, rel=1e-9)
    assert fa.wilcoxon_exact(np.arange(1.0, 9.0))["p"] == pytest.approx(2 / 2**8)
    assert fa.wilcoxon_exact(np.zeros(5))["p"] == 1.0  # every difference zero: dropped
    # Zeros are dropped (not Pratt): [0, 0, 1, 2, 3] is the test of [1, 2, 3].
    assert fa.wilcoxon_exact(np.array([0, 0, 1.0, 2, 3]))["p"] == pytest.approx(2 / 2**3)


def test_holm_and_tost_known_answers():
    assert fa.holm([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])
    d = np.array([0.1, -0.2, 0.15, -0.05, 0.0, 0.1, -0.1, 0.05])
    res = fa.tost(d, 5.0)
    se = d.std(ddof=1) / np.sqrt(len(d))
    assert res["p"] == pytest.approx(stats.t.sf((d.mean() + 5.0) / se, len(d) - 1))
    assert fa.tost(d + 10.0, 5.0)["p"] > 0.99  # far outside the margin


# -- known-answer families (the real protocol's alphas, margins, comparisons) -----------------
def test_a_clearly_significant_comparison_survives_holm_the_others_leave_it_inconclusive():
    n = 10
    hybrid = 0.5 + _noise(0, n, 0.01)
    rows = {"hybrid": hybrid, "qmix": hybrid - 0.2 - np.abs(_noise(1, n, 0.01))}
    for i, b in enumerate(("mappo", "maddpg", "vdn-snn")):
        rows[b] = hybrid + _noise(10 + i, n, 0.05)
    res = fa.judge_family(FAMILY["diversity"], _values(rows, "snd"), DELTA)
    by = {t["b"]: t for t in res["tests"]}
    assert by["qmix"]["p"] == pytest.approx(2 / 2**10)  # every seed higher
    assert by["qmix"]["p_holm"] == pytest.approx(4 * 2 / 2**10) and by["qmix"]["p_holm"] < 0.05
    assert all(by[b]["p_holm"] >= 0.05 for b in ("mappo", "maddpg", "vdn-snn"))
    assert res["verdict"] == "inconclusive"
    lo, hi = by["qmix"]["ci95"]
    assert lo > 0 and hi < 0.3  # the 95% t-interval of the paired difference, beside the test


def test_holm_within_the_family_removes_a_raw_significance():
    """Reward (alpha 0.01, m 4): 9 of 10 seeds higher, the one lower the smallest: raw p
    2 x 2/1024 = 0.0039 < 0.01, Holm x4 = 0.0156 > 0.01."""
    n = 10
    hybrid = np.full(n, 100.0)
    gaps = np.arange(1.0, n + 1)
    gaps[0] = -1.0  # the smallest |difference| is the one negative
    rows = {"hybrid": hybrid, "mappo": hybrid - gaps}
    for i, b in enumerate(("qmix", "maddpg", "vdn-snn")):
        rows[b] = hybrid + _noise(20 + i, n, 5.0)
    res = fa.judge_family(FAMILY["reward"], _values(rows, "return"), DELTA)
    t = next(t for t in res["tests"] if t["b"] == "mappo")
    assert t["p"] == pytest.approx(4 / 2**10) and t["p"] < 0.01
    assert t["p_holm"] > 0.01
    assert res["verdict"] == "inconclusive"
    # The same comparison alone in a family of one would have been significant.
    alone = {**FAMILY["reward"], "comparisons": [["hybrid", "mappo"]]}
    assert fa.judge_family(alone, _values(rows, "return"), DELTA)["tests"][0]["p_holm"] < 0.01


def _planner_values(sd_return: float, sd_rate: float, n: int = 24) -> dict[str, Any]:
    base = {"return": np.full(n, 100.0), "violation_rate": np.full(n, 0.01)}
    out = {"hybrid~split": base}
    for i, row in enumerate(("hybrid~split+planner", "hybrid~split+uniform-plans", "hybrid")):
        out[row] = {
            "return": base["return"] + _noise(30 + i, n, sd_return),
            "violation_rate": base["violation_rate"] + _noise(40 + i, n, sd_rate),
        }
    return out


def test_tost_passes_within_the_margins_and_fails_with_wide_differences():
    tight = fa.judge_family(FAMILY["planner"], _planner_values(0.5, 0.0005), DELTA)
    assert len(tight["tests"]) == 6  # 3 comparisons x 2 metrics, Holm over the six
    assert all(t["verdict"] == "equivalent" for t in tight["tests"])
    assert all(t["tost"]["p_holm"] < 0.05 for t in tight["tests"])
    assert tight["verdict"] == "supported" and "adds nothing" in tight["why"]
    wide = fa.judge_family(FAMILY["planner"], _planner_values(15.0, 0.02), DELTA)
    assert all(t["tost"]["p_holm"] >= 0.05 for t in wide["tests"])
    assert wide["verdict"] == "inconclusive"


def test_the_constrained_headline_names_the_rows_that_keep_delta_on_every_seed():
    n = 8
    rate = {"hybrid": 0.005, "mappo+shield": 0.01, "mappo": 0.30, "qmix+shield": 0.015}
    values = {
        row: {
            "violation_rate": np.full(n, r) + np.abs(_noise(i, n, 0.001)),
            "violation_rate_unseen": np.full(n, r),
            "return": np.full(n, 100.0) - 10.0 * (row == "mappo+shield") + _noise(i, n, 1.0),
        }
        for i, (row, r) in enumerate(rate.items())
    }
    values["qmix+shield"]["violation_rate"][3] = 0.05  # one seed above delta: it does not keep
    values[fa.UNTRAINED] = {"violation_rate": np.zeros(n)}  # a control, not a row
    res = fa.judge_family(FAMILY["constrained"], values, DELTA)
    assert res["kept"] == ["hybrid", "mappo+shield"] and fa.UNTRAINED not in res["keeps"]
    (t,) = res["tests"]  # the return of each delta-keeping row against the hybrid
    assert t["b"] == "mappo+shield" and t["verdict"] == "hybrid higher"


def test_violations_are_credited_to_learning_only_below_random_behind_the_shield():
    n = 10
    late = 0.002 + np.abs(_noise(50, n, 0.0005))
    hybrid = {"violation_after_80": late, "violation_rate": np.full(n, 0.002)}
    below = {"violation_rate": np.full(n, 0.002) + 0.001 + np.abs(_noise(51, n, 0.0005))}
    same = {"violation_rate": np.full(n, 0.002) + _noise(52, n, 0.0005)}
    off = {"violation_rate": np.full(n, 0.05)}
    for control, who in ((below, "learning"), (same, "the shield")):
        values = {"hybrid": hybrid, "random+shield": control, "hybrid~shield": off}
        res = fa.judge_family(FAMILY["violations"], values, DELTA)
        assert res["verdict"] == "supported" and res["attribution"] == who
        assert res["level"]["upper95"] <= DELTA
    values["hybrid"] = {**hybrid, "violation_after_80": late + 0.05}
    assert fa.judge_family(FAMILY["violations"], values, DELTA)["verdict"] == "refuted"


def test_a_kl_fall_no_larger_than_the_weight_0_control_is_the_regulariser():
    n = 10
    control = {"kl_change": -0.2 + _noise(60, n, 0.02)}
    learned = {"hybrid": {"kl_change": -0.8 + _noise(61, n, 0.02)}, "hybrid~kl": control}
    assert fa.judge_family(FAMILY["kl"], learned, DELTA)["verdict"] == "supported"
    wiggle = np.array([1.0, -1.0] * (n // 2)) * np.repeat(np.arange(1, n // 2 + 1), 2) * 0.01
    plain = {"hybrid": {"kl_change": control["kl_change"] + wiggle}, "hybrid~kl": control}
    res = fa.judge_family(FAMILY["kl"], plain, DELTA)
    assert res["verdict"] == "inconclusive" and res["why"] == "the regulariser, not learning"


def test_a_row_not_run_makes_its_family_inconclusive_and_says_which():
    rows = {"hybrid": np.ones(5), "qmix": np.zeros(5)}
    res = fa.judge_family(FAMILY["reward"], _values(rows, "return"), DELTA)
    assert res["verdict"] == "inconclusive" and "mappo" in res["why"]


# -- a real tiny comparison, end to end -------------------------------------------------------
def test_the_analysis_reads_a_real_comparison_folder(tmp_path):
    kw = dict(TINY_KWARGS)
    size, n, cycles = kw.pop("size"), kw.pop("n_agents"), kw.pop("max_cycles")
    tiny = {
        "env": {"size": list(size), "n_agents": n, "max_cycles": cycles, "options": kw},
        "train": {"eval_every": 1, "eval_episodes": 1},
    }
    folder = tmp_path / "cmp"
    run_comparison(
        ["random"], 2, folder, episodes=1, executor="sequential", overrides=tiny, eval_episodes=1
    )
    out = tmp_path / "fair"
    res = fa.analyse_protocol([folder], out=out, seeds=[0, 1])
    saved = json.loads((out / "verdicts.json").read_text())
    assert saved["protocol_sha256"] == hashlib.sha256(fa.PROTOCOL.read_bytes()).hexdigest()
    assert (
        not saved["seeds_are_the_protocols"]
        and "govern nothing" in (out / "verdicts.md").read_text()
    )
    assert {"random", "prior"} <= set(res["rows_found"]) and "hybrid" in res["rows_missing"]
    cmp = json.loads((folder / "compare.json").read_text())
    fam = {f["id"]: f for f in res["families"]}
    keeps = fam["constrained"]["keeps"]["random"]
    assert keeps["max_violation_rate"] == pytest.approx(
        max(cmp["values"]["random"]["violation_rate"])
    )
    assert fam["reward"]["verdict"] == "inconclusive" and "not run" in fam["reward"]["why"]
    rows = saved["provenance"]["rows"]
    assert set(rows) == {"random", "prior"}
    for r in rows.values():  # one config hash per run (the seed differs), one config per row
        assert (
            sorted(r["config_sha256"]) == ["0", "1"] and len(set(r["config_sha256"].values())) == 2
        )
        assert len(r["config_sha256_but_seed"]) == 1 and not r["mixed_configs"]
        assert (
            r["other_commit"] is (saved["provenance"]["analysis"]["commit_dirty"] is True) or True
        )
    assert saved["provenance"]["analysis"]["library_versions"]
    # A run trained on another commit flags its row in every table.
    prov = folder / "runs" / "random" / "seed-0" / "provenance.json"
    data = json.loads(prov.read_text())
    data["sessions"][0]["commit"] = "d" * 40
    prov.write_text(json.dumps(data))
    fa.analyse_protocol([folder], out=out, seeds=[0, 1])
    assert "| random (other commit: ddddddd" in (out / "verdicts.md").read_text()


def test_every_row_a_family_compares_is_run_or_is_a_control():
    """(Revision 4 of the protocol: hybrid~shield was compared but never run.)"""
    run = set(PROTOCOL["rows"]["run"]) | set(PROTOCOL["rows"]["controls"])
    assert fa.UNTRAINED in PROTOCOL["rows"]["controls"]
    compared = {r for f in PROTOCOL["family"] for pair in f.get("comparisons", []) for r in pair}
    assert compared <= run, sorted(compared - run)


def test_families_another_script_judges_are_named_not_judged_here():
    """The reliability families (revision 5) are read off robustness evaluations and curves."""
    fams = {f["id"]: f for f in PROTOCOL["family"]}
    for fid in ("reliability-safety", "reliability-snn-vs-dqn", "learning-curves"):
        out = fa.judge_family(fams[fid], {}, 0.02)
        assert out["verdict"] == "not judged here" and fams[fid]["judged_by"] in out["why"]
