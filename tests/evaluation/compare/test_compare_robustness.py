"""``compare --robustness``: every run evaluated under the SPECs, reported as a family apart."""

from __future__ import annotations

import json

import numpy as np
import pytest

from qnm_hw.core.errors import ConfigError
from qnm_hw.evaluation.compare.runner import run_comparison
from qnm_hw.evaluation.compare.tasks import ROBUSTNESS_DIR

SPECS = ["obs-noise:0.2", "adversarial:0.1"]


@pytest.fixture(scope="module")
def compared(tmp_path_factory):
    from qnm_hw.env.config import TINY_KWARGS

    kw = dict(TINY_KWARGS)
    size, n, _ = kw.pop("size"), kw.pop("n_agents"), kw.pop("max_cycles")
    tiny = {
        "env": {"size": list(size), "n_agents": n, "max_cycles": 10, "options": kw},
        "train": {"eval_every": 1, "eval_episodes": 1},
    }
    out = tmp_path_factory.mktemp("cmp-robust")
    kwargs = dict(episodes=1, executor="sequential", overrides=tiny, eval_episodes=2)
    result = run_comparison(["vdn"], 2, out, robustness=SPECS, **kwargs)
    return out, result, tiny, kwargs


def test_every_run_holds_its_robustness_evaluation_and_the_family_reads_it(compared):
    out, result, _, _ = compared
    fam = result["robustness"]
    assert fam["conditions"] == SPECS and fam["specs"] == SPECS
    for algo in result["algos"]:
        for k in range(2):
            saved = json.loads(
                (out / "runs" / algo / f"seed-{k}" / ROBUSTNESS_DIR / "robustness.json").read_text()
            )
            assert saved["specs"] == SPECS and saved["episodes"] == 2
            for c in (c for sw in saved["sweeps"] for c in sw["conditions"]):
                got = fam["values"][algo][c["label"]]["return_drop"][k]
                if c["status"] == "ok":
                    assert got == pytest.approx(c["summary"]["return_drop"]["mean"])
                else:
                    assert np.isnan(got) or got is None
    assert fam["status"]["random"]["adversarial:0.1"].startswith("not available")
    assert fam["status"]["vdn"]["adversarial:0.1"] == "ok"


def test_the_family_has_the_same_statistics_and_its_own_holm_correction(compared):
    out, result, _, _ = compared
    fam = result["robustness"]
    tests = fam["tests"]["obs-noise:0.2"]["return"]
    assert set(tests) == {"random", "prior"} and "p_holm" in tests["prior"]
    assert tests["prior"]["p_holm"] >= tests["prior"]["p_value"]
    s = fam["summaries"]["obs-noise:0.2"]["policy_deviation"]["vdn"]
    assert set(s) >= {"iqm", "iqm_ci", "mean", "mean_ci", "n"} and s["n"] == 2
    present = sum(
        t is not None for per in fam["tests"].values() for m in per.values() for t in m.values()
    )
    assert fam["correction"]["tests"] == present
    # the nominal family is corrected over the nominal tests only, as without --robustness
    nominal = sum(t is not None for per in result["tests"].values() for t in per.values())
    assert result["correction"]["tests"] == nominal
    pooled = fam["pooled"]["vdn"]["obs-noise:0.2"]["return_drop"]
    assert pooled["n"] == 4  # 2 episodes x 2 seeds, paired
    md = (out / "compare.md").read_text()
    assert "## Robustness" in md and "### adversarial:0.1" in md and "not available" in md
    lines = (out / "tables" / "robustness.csv").read_text().splitlines()
    assert lines[0].startswith("condition,measure,algo,n,iqm")
    assert len(lines) == 1 + len(SPECS) * len(fam["measures"]) * len(result["algos"])


def test_a_rerun_reuses_the_runs_and_another_spec_reevaluates_them(compared):
    out, _, tiny, kwargs = compared
    seen = []
    run_comparison(["vdn"], 2, out, robustness=SPECS, on_result=seen.append, **kwargs)
    assert {o.result["status"] for o in seen} == {"reused"}
    seen.clear()
    again = run_comparison(
        ["vdn"], 2, out, robustness=["obs-stale:2"], on_result=seen.append, **kwargs
    )
    assert {o.result["status"] for o in seen} == {"evaluated"}
    assert again["robustness"]["conditions"] == ["obs-stale:2"]


def test_a_bad_spec_is_refused_before_any_run(tmp_path, compared):
    _, _, tiny, kwargs = compared
    with pytest.raises(ConfigError, match="unknown perturbation kind"):
        run_comparison(["vdn"], 1, tmp_path / "cmp", robustness=["nope:1"], **kwargs)
    assert not (tmp_path / "cmp").exists()
