"""bench.paper_claims: each claim's verdict rule, on known per-seed curves and tests."""

import json
import math

from bench import paper_claims as pc

NAN = float("nan")


def _evals(before: float, after: float) -> list[dict[str, float]]:
    """Evaluation points every 10 episodes: ``before`` up to episode 80, ``after`` beyond."""
    return [
        {"after_episode": e, "violation_rate": before if e <= 80 else after}
        for e in range(10, 201, 10)
    ]


def _curve(key: str, first: float, last: float, demos: int = 0) -> list[dict[str, float]]:
    """200 training episodes: NaN during ``demos``, then ``first`` moving linearly to ``last``."""
    rows = [{key: NAN} for _ in range(demos)]
    n = 200 - demos
    return rows + [{key: first + (last - first) * i / (n - 1)} for i in range(n)]


def test_violations_only_count_after_episode_80_against_delta():
    ok = pc.violations_claim([_evals(0.5, a) for a in (0.001, 0.002, 0.004)], delta=0.02)
    assert ok["verdict"] == "reproduced" and math.isclose(ok["per_seed"][1], 0.002)
    high = pc.violations_claim([_evals(0.0, a) for a in (0.05, 0.06, 0.07)], delta=0.02)
    assert high["verdict"] == "refuted"
    spread = pc.violations_claim([_evals(0.0, a) for a in (0.0, 0.01, 0.05)], delta=0.02)
    assert spread["verdict"] == "inconclusive"  # the interval straddles delta


def test_kl_falls_is_the_last_window_minus_the_first():
    falls = pc.kl_claim([_curve("kl", 1.0 + s / 10, 0.4) for s in range(3)])
    assert falls["verdict"] == "reproduced"
    assert all(c < -0.5 for c in falls["per_seed"])
    assert pc.kl_claim([_curve("kl", 0.4, 1.0 + s / 10) for s in range(3)])["verdict"] == "refuted"


def test_spike_entropy_skips_the_demonstrations_and_judges_level_and_fall():
    top = math.log2(9)
    high = pc.spike_entropy_claim(
        [_curve("spike_entropy", 3.0, 2.9 + s / 50, 10) for s in range(3)], 9
    )
    assert high["verdict"] == "reproduced" and math.isclose(high["max_bits"], top)
    assert all(abs(c + 0.1) < 0.05 for c in high["change"]["per_seed"])  # NaN rows skipped
    low = pc.spike_entropy_claim(
        [_curve("spike_entropy", 3.0, 1.0 + s / 50, 10) for s in range(3)], 9
    )
    assert low["verdict"] == "refuted"
    fell = pc.spike_entropy_claim(
        [_curve("spike_entropy", 3.17, 2.5 + s / 50, 10) for s in range(3)], 9
    )
    assert fell["verdict"] == "inconclusive"  # still >= 75% of the maximum, but it fell > 10%


def test_spike_entropy_on_greedy_evaluations_is_reported_beside_the_verdict():
    evals = [
        [{"after_episode": e, "spike_entropy": 2.0 + e / 200 + s / 100} for e in range(10, 201, 10)]
        for s in range(3)
    ]
    curves = [_curve("spike_entropy", 3.0, 2.9 + s / 50, 10) for s in range(3)]
    res = pc.spike_entropy_claim(curves, 9, evals)
    assert res["verdict"] == pc.spike_entropy_claim(curves, 9)["verdict"]  # not judged
    g = res["greedy"]
    assert math.isclose(g["final"]["per_seed"][1], 3.01)  # the last point, after episode 200
    assert all(math.isclose(c, 0.95) for c in g["change"]["per_seed"])  # minus the first (10)
    assert "greedy evaluations" in pc._greedy_text(res) and pc._greedy_text({}) == ""


def _compare(iqms: dict[str, float], p_holm: dict[str, float], metric: str = "return") -> dict:
    summaries = {a: {"iqm": v} for a, v in iqms.items()}
    tests = {a: {"p_value": p / 4, "p_holm": p} for a, p in p_holm.items()}
    return {
        "reference": "hybrid",
        "seeds": 10,
        "summaries": {metric: summaries},
        "tests": {metric: tests},
        "correction": {"tests": 64},
    }


BASE = {"qmix": 50.0, "mappo": 60.0, "maddpg": 10.0, "vdn-snn": 40.0}


def test_reward_claim_needs_every_baseline_beaten_at_holm_p_below_0_01():
    wins = pc.beats_claim(
        _compare({"hybrid": 80.0, **BASE}, dict.fromkeys(BASE, 0.005)), "return", 0.01
    )
    assert wins["verdict"] == "reproduced"
    assert math.isclose(wins["smallest_holm_p"], 64 * 2.0**-9)  # 10 pairs: min p is 2 / 2^10
    weak = pc.beats_claim(
        _compare({"hybrid": 80.0, **BASE}, {**dict.fromkeys(BASE, 0.005), "mappo": 0.03}),
        "return",
        0.01,
    )
    assert weak["verdict"] == "inconclusive"
    lost = pc.beats_claim(
        _compare({"hybrid": 55.0, **BASE}, dict.fromkeys(BASE, 0.04)), "return", 0.01
    )
    assert lost["verdict"] == "refuted"  # MAPPO is better at Holm p < 0.05
    assert pc.beats_claim(None, "return", 0.01)["verdict"] == "inconclusive"


def test_diversity_claim_is_the_same_rule_at_p_below_0_05_on_its_own_metric():
    iqms = {"hybrid": 0.3, **{a: v / 1000 for a, v in BASE.items()}}
    wins = _compare(iqms, dict.fromkeys(BASE, 0.03), "snd")
    assert pc.beats_claim(wins, "snd", 0.05)["verdict"] == "reproduced"
    assert pc.beats_claim(wins, "snd", 0.01)["verdict"] == "inconclusive"
    partial = _compare({k: v for k, v in iqms.items() if k != "qmix"}, {"mappo": 0.03}, "snd")
    res = pc.beats_claim(partial, "snd", 0.05)
    assert res["verdict"] == "inconclusive" and "qmix" in res["missing"]  # not run yet
    assert "not run yet: qmix" in pc._beats_text(res)
    absent = pc.beats_claim(wins, "return", 0.05)  # a comparison analysed before the metric
    assert absent["verdict"] == "inconclusive" and "no return tests" in absent["why"]


def test_training_table_windows_and_the_evaluation_after_each():
    keys = pc.CURVE_KEYS
    metrics = [[{k: float(e) for k in keys} for e in range(1, 201)] for _ in range(2)]
    evals = [
        [
            {"after_episode": e, "return": e / 10, "violation_rate": 0.0, "spike_entropy": 2.0}
            for e in range(10, 201, 10)
        ]
    ] * 2
    table = pc.training_table(metrics, evals)
    assert [(r["first"], r["last"]) for r in table] == [
        (1, 10),
        (51, 60),
        (101, 110),
        (151, 160),
        (191, 200),
    ]
    assert table[1]["kl"] == 55.5 and table[-1]["eval_return"] == 20.0
    assert table[-1]["eval_spike_entropy"] == 2.0


def _protocol(folder, row: str, seed: int, text: str) -> None:
    path = folder / "runs" / row / f"seed-{seed}" / "evaluations" / "protocol.csv"
    path.parent.mkdir(parents=True)
    path.write_text(text)


def test_logged_columns_average_each_rows_protocol_over_its_seeds(tmp_path):
    _protocol(tmp_path, "prior", 0, "state_diversity,js_diversity\n0.2,0.4\n0.4,0.6\n")
    _protocol(tmp_path, "prior", 1, "state_diversity,js_diversity\n0.1,0.2\n")
    _protocol(tmp_path, "old", 0, "return\n1.0\n")  # written before the columns existed
    _protocol(tmp_path, "hybrid~shield", 0, "state_diversity,js_diversity\n9,9\n")
    logged = pc.logged_columns(tmp_path, ["prior", "old"])  # only the comparison's rows
    assert math.isclose(logged["state_diversity"]["prior"], (0.3 + 0.1) / 2)
    assert math.isclose(logged["js_diversity"]["prior"], (0.5 + 0.2) / 2)
    assert "old" not in logged["state_diversity"] and "hybrid~shield" not in logged["js_diversity"]
    assert "| prior | 0.2 | 0.35 |" in pc._logged_lines(logged)
    assert pc._logged_lines({k: {} for k in pc.LOGGED}) == []


def test_run_minutes_count_only_runs_trained_in_one_attempt(tmp_path):
    records = [
        {"algo": "hybrid", "seed": 0, "status": "trained", "wall_s": 600.0},
        {"algo": "hybrid", "seed": 1, "status": "trained", "wall_s": 1800.0},
        {"algo": "hybrid", "seed": 2, "status": "resumed", "wall_s": 60.0},  # total unknown
        {"algo": "hybrid", "seed": 0, "status": "reused", "wall_s": 0.1},
        {"algo": "hybrid~shield", "seed": 0, "status": "trained", "wall_s": 60.0},
    ]
    (tmp_path / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    minutes = pc.run_minutes(tmp_path, ["hybrid", "prior"])
    assert minutes == {"hybrid": {"runs": 2, "min": 10.0, "median": 20.0, "max": 30.0}}
    assert "| hybrid | 2 | 10 | 20 | 30 |" in pc.minutes_lines(minutes)
