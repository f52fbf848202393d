"""bench/learning_curves.py: a real tiny comparison's curves against a hand computation from its
CSVs, the rules on curves written by hand, and bad input (one line, exit 2, nothing written)."""

from __future__ import annotations

import csv
import itertools
import json
import math
import statistics

import pytest
from scipy import stats

from bench import learning_curves as lc
from qnm_hw.env.config import TINY_KWARGS
from qnm_hw.evaluation.compare.runner import run_comparison

ROWS = ["vdn-snn", "vdn-dqn"]
LAST, FRACTION = 2, 0.9


@pytest.fixture(scope="module")
def compared(tmp_path_factory):
    """vdn-snn and vdn-dqn, 2 seeds of 4 tiny episodes, a greedy evaluation after each."""
    kw = dict(TINY_KWARGS)
    size, n = kw.pop("size"), kw.pop("n_agents")
    kw.pop("max_cycles")
    tiny = {
        "env": {"size": list(size), "n_agents": n, "max_cycles": 15, "options": kw},
        "neuro": {"n_hidden": 32, "steps_per_decision": 10},
        "train": {"eval_every": 1, "eval_episodes": 1, "batch_size": 8},
    }
    folder = tmp_path_factory.mktemp("curves") / "cmp"
    run_comparison(ROWS, 2, folder, episodes=4, executor="sequential", overrides=tiny)
    return folder


def _csv(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _by_hand(run_dir):
    """(convergence episode, stability variance) from the run's eval.csv and metrics.csv."""
    episodes = len(_csv(run_dir / "metrics.csv"))
    points = {}
    for r in _csv(run_dir / "eval.csv"):
        points.setdefault(int(r["after_episode"]), []).append(float(r["return"]))
    curve = sorted((k, sum(v) / len(v)) for k, v in points.items())
    late = [ret for k, ret in curve if k > episodes - LAST]
    final = sum(late) / len(late)
    reached = [k for k, ret in curve if ret >= FRACTION * final]
    return (reached[0] if final > 0 else math.nan), statistics.variance(late)


def _interval(values):
    v = [x for x in values if math.isfinite(x)]
    if len(v) < 2:
        return [None, None]
    h = stats.t.ppf(0.975, len(v) - 1) * statistics.stdev(v) / math.sqrt(len(v))
    return [pytest.approx(statistics.mean(v) - h), pytest.approx(statistics.mean(v) + h)]


def _wilcoxon_by_enumeration(d):
    d = [x for x in d if x != 0]
    if not d:
        return 1.0
    ranks = stats.rankdata([abs(x) for x in d])
    w = sum(r for r, x in zip(ranks, d, strict=True) if x > 0)
    null = [sum(r for r, s in zip(ranks, signs, strict=True) if s) for signs in
            itertools.product([0, 1], repeat=len(d))]  # fmt: skip
    low = sum(x <= w for x in null) / len(null)
    high = sum(x >= w for x in null) / len(null)
    return min(1.0, 2 * min(low, high))


def test_the_numbers_are_the_hand_computation_from_the_csvs(compared, tmp_path):
    args = [str(compared), "--rows", ",".join(ROWS), "--last", str(LAST), "--out", str(tmp_path)]
    assert lc.main(args) == 0
    saved = json.loads((tmp_path / "learning_curves.json").read_text())
    assert "| vdn-snn | 0 |" in (tmp_path / "learning_curves.md").read_text()
    hand = {r: {k: _by_hand(compared / "runs" / r / f"seed-{k}") for k in (0, 1)} for r in ROWS}
    for i, q in enumerate(lc.QUANTITIES):
        per = {r: [hand[r][k][i] for k in (0, 1)] for r in ROWS}
        for r in ROWS:
            got = [saved["per_seed"][r][str(k)][q] for k in (0, 1)]
            assert got == [None if math.isnan(v) else pytest.approx(v) for v in per[r]], (r, q)
            assert saved["summary"][r][q]["ci95"] == _interval(per[r]), (r, q)
        d = [a - b for a, b in zip(*per.values(), strict=True) if math.isfinite(a - b)]
        diff = saved["difference"][q]
        assert diff["n"] == len(d) and diff["ci95"] == _interval(d)
        assert diff["wilcoxon"]["p"] == pytest.approx(_wilcoxon_by_enumeration(d))
    # the comparison above is not of NaNs only: some seed has a convergence episode
    conv = [saved["per_seed"][r][str(k)]["convergence_episode"] for r in ROWS for k in (0, 1)]
    assert any(v is not None for v in conv), conv


def _write_run(folder, row, seed, curve, *, every=1, episodes=None, per_point=1):
    """A run folder whose greedy evaluations (every ``every`` episodes) average to ``curve``."""
    run = folder / "runs" / row / f"seed-{seed}"
    run.mkdir(parents=True)
    episodes = len(curve) * every if episodes is None else episodes
    metrics = ["episode,return"] + [f"{e},0" for e in range(episodes)]
    (run / "metrics.csv").write_text("\n".join(metrics) + "\n")
    lines = ["after_episode,eval_episode,return"]
    for k, ret in enumerate(curve, start=1):  # per_point episodes spread around ret
        lines += [f"{k * every},{j},{ret + j - (per_point - 1) / 2}" for j in range(per_point)]
    (run / "eval.csv").write_text("\n".join(lines) + "\n")


def test_the_rules_on_curves_written_by_hand(tmp_path):
    _write_run(tmp_path, "a", 0, [2, 5, 9, 10, 8, 12], per_point=3)
    _write_run(tmp_path, "a", 1, [-5, -3, -2, -1, -4, -2])
    _write_run(tmp_path, "b", 0, [10, 10, 10, 10, 10, 10])
    _write_run(tmp_path, "b", 1, [1, 2, 3, 4, 5, 6])
    res = lc.analyse(tmp_path, ["a", "b"], 0.9, 4)
    a0, a1 = res["per_seed"]["a"][0], res["per_seed"]["a"][1]
    # late points 9, 10, 8, 12: final 9.75, first point >= 8.775 after episode 3
    assert a0["final_return"] == pytest.approx(9.75) and a0["convergence_episode"] == 3
    assert a0["stability_variance"] == pytest.approx(8.75 / 3) and a0["late_points"] == 4
    assert math.isnan(a1["convergence_episode"])  # final return -2.25: no target
    assert res["per_seed"]["b"][0]["convergence_episode"] == 1
    assert res["per_seed"]["b"][0]["stability_variance"] == 0.0
    # b seed 1: late points 3, 4, 5, 6, final 4.5: the first point >= 4.05 is after episode 5
    assert res["per_seed"]["b"][1]["convergence_episode"] == 5
    assert res["difference"]["convergence_episode"]["n"] == 1  # seed 1 has no pair
    assert res["difference"]["convergence_episode"]["mean"] == pytest.approx(3 - 1)


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--rows", "a"], "two different rows"),
        (["--rows", "a,a"], "two different rows"),
        (["--rows", "a,b", "--fraction", "1.5"], "--fraction must lie in (0, 1]"),
        (["--rows", "a,b", "--fraction", "nan"], "--fraction must lie in (0, 1]"),
        (["--rows", "a,b", "--last", "1"], "--last must be at least 2"),
        (["--rows", "a,missing"], "holds no seed-K run"),
        (["--rows", "a,sparse", "--last", "2"], "pass --last 4 or more"),
        (["--rows", "a,short"], "has not finished"),
    ],
)
def test_bad_input_is_one_line_exit_2_and_nothing_written(tmp_path, capsys, args, needle):
    folder = tmp_path / "cmp"
    _write_run(folder, "a", 0, [1, 2, 3, 4])
    _write_run(folder, "b", 0, [1, 2, 3, 4])
    _write_run(folder, "short", 0, [1, 2], episodes=4)
    _write_run(folder, "sparse", 0, [1, 2], every=2)
    out = tmp_path / "out"
    assert lc.main([str(folder), *args, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1, err
    assert not out.exists()
