"""bench.paper_ablations: paired per-seed differences of an analysed ablation comparison."""

import json
import math

import pytest

from bench import paper_ablations as pa

KEYS = ("return", "violation_rate", "coverage", "return_unseen", "snd")


def _row(ret: list[float], **other: list[float]) -> dict[str, list[float]]:
    n = len(ret)
    return {"return": ret, **{k: other.get(k, [0.0] * n) for k in KEYS[1:]}}


def _compare() -> dict:
    return {
        "seeds": 4,
        "values": {
            "hybrid": _row([100.0, 90.0, 80.0, 70.0], coverage=[0.5, 0.4, 0.5, 0.4]),
            "hybrid~shield": _row([110.0, 101.0, 92.0, 79.0], violation_rate=[0.1] * 4),
            "hybrid~planner": _row([100.0, 90.0, 80.0, 70.0], coverage=[0.5, 0.4, 0.5, 0.4]),
            "prior": _row([30.0, 30.0, 30.0, 30.0]),
        },
    }


def test_each_ablation_is_paired_with_the_hybrid_by_seed_and_holm_runs_over_the_table():
    res = pa.ablations(_compare())
    assert set(res["ablate"]) == {"shield", "planner"}  # reference rows are not ablations
    shield = res["ablate"]["shield"]
    assert [shield["per_seed"][str(k)]["return"] for k in range(4)] == [10.0, 11.0, 12.0, 9.0]
    mean, low, high = shield["diff"]["return"]
    assert math.isclose(mean, 10.5) and low < 10.5 < high
    # Seed-to-seed spread of the hybrid itself cancels: only the paired difference is tested.
    assert shield["p"]["return"] < 0.001 and shield["p_holm"]["return"] >= shield["p"]["return"]
    assert math.isnan(shield["p"]["violation_rate"])  # no spread: no test, not p = 0
    assert res["ablate"]["planner"]["diff"]["return"][0] == 0.0


def test_a_comparison_without_ablations_or_hybrid_is_refused():
    data = _compare()
    data["values"] = {k: v for k, v in data["values"].items() if "~" not in k}
    with pytest.raises(SystemExit, match="no ablation row"):
        pa.ablations(data)
    with pytest.raises(SystemExit, match="no hybrid row"):
        pa.ablations({"seeds": 1, "values": {"prior": _row([1.0])}})


def test_main_writes_the_table_and_copies_the_comparison(tmp_path, monkeypatch):
    folder = tmp_path / "cmp"
    folder.mkdir()
    (folder / "compare.json").write_text(json.dumps(_compare()))
    (folder / "compare.md").write_text("# c\n")
    (folder / "compare.png").write_bytes(b"\x89PNG")
    (folder / "compare.pdf").write_bytes(b"%PDF")
    monkeypatch.setattr(pa, "OUT", tmp_path / "out")
    pa.main([str(folder)])
    out = tmp_path / "out"
    assert (out / "compare.png").read_bytes() == b"\x89PNG"
    assert (out / "compare.pdf").read_bytes() == b"%PDF"
    assert "| shield | 0,1,2,3 | 10.5 [" in (out / "ablations.md").read_text()
    saved = json.loads((out / "ablations.json").read_text())
    assert saved["ablate"]["shield"]["p"]["violation_rate"] is None  # NaN stored as null


def test_main_adds_each_rows_run_minutes_from_the_runs_results_log(tmp_path, monkeypatch):
    folder, runs = tmp_path / "cmp", tmp_path / "runs"
    folder.mkdir()
    runs.mkdir()
    (folder / "compare.json").write_text(json.dumps(_compare()))
    (folder / "compare.md").write_text("# c\n")
    (folder / "compare.png").write_bytes(b"\x89PNG")
    log = [
        {"algo": "hybrid~shield", "seed": 0, "status": "trained", "wall_s": 600.0},
        {"algo": "hybrid~shield", "seed": 1, "status": "trained", "wall_s": 1200.0},
        {"algo": "prior", "seed": 0, "status": "trained", "wall_s": 60.0},  # not an ablation row
    ]
    (runs / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in log))
    monkeypatch.setattr(pa, "OUT", tmp_path / "out")
    pa.main([str(folder), "--runs", str(runs)])
    saved = json.loads((tmp_path / "out" / "ablations.json").read_text())
    assert saved["run_minutes"] == {
        "hybrid~shield": {"runs": 2, "min": 10.0, "median": 15.0, "max": 20.0}
    }
    assert "| hybrid~shield | 2 | 10 | 15 | 20 |" in (tmp_path / "out" / "ablations.md").read_text()


def test_runs_without_a_results_log_is_refused(tmp_path, monkeypatch):
    folder = tmp_path / "cmp"
    folder.mkdir()
    (folder / "compare.json").write_text(json.dumps(_compare()))
    monkeypatch.setattr(pa, "OUT", tmp_path / "out")
    with pytest.raises(SystemExit, match="results.jsonl does not exist"):
        pa.main([str(folder), "--runs", str(tmp_path / "nowhere")])
    assert not (tmp_path / "out").exists()  # nothing half-written
