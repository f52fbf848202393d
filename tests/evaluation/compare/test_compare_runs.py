"""`compare` end to end on the tiny environment: local executor, reuse, resume, outputs."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from qnm_hw.core.errors import UserError
from qnm_hw.evaluation.compare.runner import METRICS, RunsFailed, run_comparison, run_metrics


@pytest.fixture(scope="module")
def compared(tmp_path_factory):
    """vdn vs the reference rows, 2 seeds, 2 episodes, on 2 spawned local processes."""
    from qnm_hw.env.config import TINY_KWARGS

    kw = dict(TINY_KWARGS)
    size, n, cycles = kw.pop("size"), kw.pop("n_agents"), kw.pop("max_cycles")
    tiny = {
        "env": {"size": list(size), "n_agents": n, "max_cycles": cycles, "options": kw},
        "train": {"eval_every": 2, "eval_episodes": 1},
    }
    out = tmp_path_factory.mktemp("cmp")
    seen = []
    result = run_comparison(
        ["vdn"],
        2,
        out,
        episodes=2,
        executor="local",
        jobs=2,
        overrides=tiny,
        on_result=seen.append,
    )
    return out, result, seen, tiny


def test_every_run_is_a_normal_run_directory(compared):
    out, result, seen, _ = compared
    assert result["algos"] == ["vdn", "random", "prior"] and result["reference"] == "vdn"
    assert sorted((o.task.algo, o.task.seed) for o in seen) == sorted(
        (a, k) for a in ("vdn", "random", "prior") for k in range(2)
    )
    assert {o.result["status"] for o in seen} == {"trained"}
    assert len({o.result["pid"] for o in seen}) >= 2  # ran in parallel worker processes
    for algo in result["algos"]:
        for k in range(2):
            run = out / "runs" / algo / f"seed-{k}"
            assert (run / "checkpoints" / "ep-000002").is_dir()
            assert f'algo = "{algo}"' in (run / "config.toml").read_text()
            assert f"seed = {k}" in (run / "config.toml").read_text()


def test_outputs_hold_the_numbers_of_the_runs(compared):
    out, result, _, _ = compared
    saved = json.loads((out / "compare.json").read_text())
    for algo in result["algos"]:
        for k in range(2):
            direct = run_metrics(out / "runs" / algo / f"seed-{k}")
            for m in METRICS:
                v = saved["values"][algo][m.key][k]
                if v is None:
                    assert not np.isfinite(direct[m.key])
                else:
                    assert v == pytest.approx(direct[m.key])
    # the reference rows have no network, so no energy; the learner has one
    assert saved["summaries"]["energy_per_decision_j"]["random"] is None
    assert saved["summaries"]["energy_per_decision_j"]["vdn"]["iqm"] > 0
    assert set(saved["tests"]["coverage"]) == {"random", "prior"}
    assert "p_holm" in saved["tests"]["coverage"]["prior"]
    for m in METRICS:
        lines = (out / "tables" / f"{m.key}.csv").read_text().splitlines()
        assert lines[0].startswith("algo,n,mean,mean_ci_low")
        assert [ln.split(",")[0] for ln in lines[1:]] == ["vdn", "random", "prior"]
    assert (out / "compare.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "compare.pdf").read_bytes()[:5] == b"%PDF-"
    md = (out / "compare.md").read_text()
    assert "Where vdn loses" in md and "### coverage (fraction)" in md


def test_finished_runs_are_reused_and_interrupted_ones_resume(compared):
    out, _, _, tiny = compared
    victim = out / "runs" / "vdn" / "seed-1"
    before = (out / "runs" / "vdn" / "seed-0" / "metrics.csv").read_bytes()
    shutil.rmtree(victim / "checkpoints" / "ep-000002")  # killed during its last episode
    seen = []
    run_comparison(
        ["vdn"], 2, out, episodes=2, executor="sequential", overrides=tiny, on_result=seen.append
    )
    status = {(o.task.algo, o.task.seed): o.result["status"] for o in seen}
    assert status.pop(("vdn", 1)) == "resumed"
    assert set(status.values()) == {"reused"}
    assert (victim / "checkpoints" / "ep-000002").is_dir()
    assert (out / "runs" / "vdn" / "seed-0" / "metrics.csv").read_bytes() == before


def test_a_changed_config_is_refused_not_mixed_in(compared):
    out, _, _, tiny = compared
    with pytest.raises(UserError, match="different config") as err:
        run_comparison(["vdn"], 1, out, episodes=3, executor="sequential", overrides=tiny)
    assert not isinstance(err.value, RunsFailed)  # refused up front, not after running


def test_bad_input_is_refused_before_anything_runs(tmp_path, tiny):
    from qnm_hw.evaluation.compare.runner import parse_algos

    with pytest.raises(UserError, match="unknown algorithm.*nope"):
        parse_algos("vdn,nope")
    with pytest.raises(UserError, match="--seeds"):
        run_comparison(["vdn"], 0, tmp_path, overrides=tiny)
    with pytest.raises(UserError, match="unknown executor"):
        run_comparison(["vdn"], 1, tmp_path, executor="slurm", overrides=tiny)
    assert not (tmp_path / "runs").exists()


def test_a_run_saved_before_a_key_existed_is_reused_if_the_key_is_at_its_default(compared):
    """A key added later is absent from older run files: at its model default it is the same run."""
    out, _, _, tiny = compared
    saved = out / "runs" / "vdn" / "seed-0" / "config.toml"
    text = saved.read_text()
    assert "flat_plan_alpha = 0.01" in text  # a key with a model default
    saved.write_text(text.replace("flat_plan_alpha = 0.01\n", ""))
    seen = []
    run_comparison(
        ["vdn"], 1, out, episodes=2, executor="sequential", overrides=tiny, on_result=seen.append
    )
    assert [o.result["status"] for o in seen if o.task.algo == "vdn"] == ["reused"]
    saved.write_text(text.replace("flat_plan_alpha = 0.01\n", "flat_plan_alpha = 0.05\n"))
    with pytest.raises(UserError, match="different config"):
        run_comparison(["vdn"], 1, out, episodes=2, executor="sequential", overrides=tiny)
    saved.write_text(text)


def test_a_protocol_evaluated_before_a_column_existed_is_redone_with_the_same_episodes(compared):
    """A protocol file without ``state_diversity`` and ``snd`` is stale: the run is not retrained,
    its protocol is evaluated again from the final checkpoint, and the old columns agree."""
    import csv

    out, _, _, tiny = compared
    run = out / "runs" / "vdn" / "seed-0"
    metrics_before = (run / "metrics.csv").read_bytes()
    path = run / "evaluations" / "protocol.csv"
    rows = list(csv.DictReader(path.read_text().splitlines()))
    assert {"state_diversity", "snd"} <= set(rows[0])
    cols = [c for c in rows[0] if c not in ("state_diversity", "snd")]
    with path.open("w", newline="") as f:  # as an older qnm-hw wrote it
        writer = csv.DictWriter(f, fieldnames=cols, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    seen = []
    run_comparison(
        ["vdn"], 1, out, episodes=2, executor="sequential", overrides=tiny, on_result=seen.append
    )
    assert [o.result["status"] for o in seen if o.task.algo == "vdn"] == ["evaluated"]
    again = list(csv.DictReader(path.read_text().splitlines()))
    assert all(r["snd"] != "" for r in again)  # the behavioural diversity probe ran
    timing = ("episode_time_s", "decision_latency_ms")  # wall clock, not results
    for old, new in zip(rows, again, strict=True):
        assert {k: v for k, v in new.items() if not k.endswith(timing)} == {
            k: v for k, v in old.items() if not k.endswith(timing)
        }
    assert (run / "metrics.csv").read_bytes() == metrics_before  # not retrained


def test_a_comparison_can_start_at_any_seed_and_records_provenance(tmp_path):
    """--first-seed: the protocol's reported seeds (1000..) and validation seeds (100..)."""
    from qnm_hw.env.config import TINY_KWARGS
    from qnm_hw.evaluation.compare.runner import plan_tasks

    kw = dict(TINY_KWARGS)
    size, n, cycles = kw.pop("size"), kw.pop("n_agents"), kw.pop("max_cycles")
    tiny = {"env": {"size": list(size), "n_agents": n, "max_cycles": cycles, "options": kw}}
    tasks = plan_tasks(["random+shield"], 2, tmp_path, episodes=1, overrides=tiny, first_seed=100)
    assert sorted({t.seed for t in tasks}) == [100, 101]
    assert {t.out.rsplit("/", 1)[1] for t in tasks} == {"seed-100", "seed-101"}
    result = run_comparison(
        ["random+shield"], 2, tmp_path, episodes=1, executor="sequential", overrides=tiny,
        eval_episodes=1, first_seed=100,
    )  # fmt: skip
    assert result["first_seed"] == 100 and len(result["values"]["random+shield"]["return"]) == 2
    rows = result["provenance"]["rows"]
    assert rows["random+shield"]["shielded"] == [True] and rows["random"]["shielded"] == [False]
    assert not any(r["other_commit"] for r in rows.values())
    assert "Every row's runs were trained on this commit." in (tmp_path / "compare.md").read_text()
    with pytest.raises(UserError, match="first-seed"):
        plan_tasks(["random"], 1, tmp_path, first_seed=-1)
