"""bench/fair_tuning.py: the protocol's select_by rule on known numbers, and a tiny tuning run
that records every configuration, chooses by the rule and resumes."""

from __future__ import annotations

import json
import tomllib

import numpy as np
import pytest
import tomli_w

from bench import fair_analysis, fair_tuning
from qnm_hw.env.config import TINY_KWARGS
from qnm_hw.evaluation.compare.runner import RESULTS_FILE, ResultsLog


def _config(index: int, ret: float, rate: float, complete: bool = True) -> dict:
    return {
        "index": index,
        "overrides": {"i": index},
        "complete": complete,
        "mean_return": ret,
        "mean_violation_rate": rate,
    }


def test_select_by_the_best_mean_return_ties_to_the_earlier_configuration():
    configs = [_config(0, 50.0, 0.3), _config(1, 60.0, 0.5), _config(2, 60.0, 0.1)]
    assert fair_tuning.choose(configs, False, 0.02)["chosen"] == 1  # 1 and 2 tie: the earlier


def test_a_constrained_row_chooses_among_the_configurations_within_delta_if_any():
    configs = [_config(0, 50.0, 0.01), _config(1, 90.0, 0.05), _config(2, 70.0, 0.02)]
    res = fair_tuning.choose(configs, True, 0.02)
    assert res["chosen"] == 2 and "<= 0.02" in res["why"]
    over = [_config(0, 50.0, 0.03), _config(1, 90.0, 0.05)]
    res = fair_tuning.choose(over, True, 0.02)
    assert res["chosen"] == 1 and "no configuration" in res["why"]


def test_no_choice_until_every_configuration_is_complete():
    configs = [_config(0, 50.0, 0.01), _config(1, 90.0, 0.05, complete=False)]
    res = fair_tuning.choose(configs, False, 0.02)
    assert res["chosen"] is None and "incomplete" in res["why"]


def test_the_chosen_configurations_make_one_config_the_derived_rows_share():
    result = {
        "rows": {
            "hybrid": {"chosen": 1, "overrides": {"neuro": {"lr": 0.0005}}},
            "mappo": {"chosen": 2, "overrides": {"algorithms": {"mappo": {"lr": 0.0014}}}},
            "qmix": {"chosen": 0, "overrides": {"algorithms": {"qmix": {"schedule": "budget"}}}},
        }
    }
    rows = ["hybrid", "hybrid~kl", "mappo+shield", "mappo-lag", "qmix+shield"]
    merged = fair_tuning.chosen_config(result, rows)
    assert merged["neuro"] == {"lr": 0.0005}
    assert merged["algorithms"]["mappo-lag"] == merged["algorithms"]["mappo"] == {"lr": 0.0014}
    assert "qmix+shield" not in merged["algorithms"]  # a shielded row reads its learner's table
    clash = {"rows": {**result["rows"], "x": {"chosen": 0, "overrides": {"neuro": {"lr": 0.1}}}}}
    with pytest.raises(ValueError, match="neuro.lr"):
        fair_tuning.chosen_config(clash, rows)
    result["rows"]["qmix"]["chosen"] = None
    result["rows"]["qmix"]["why"] = "incomplete"
    with pytest.raises(ValueError, match="qmix"):
        fair_tuning.chosen_config(result, rows)


def test_which_rows_the_violation_filter_applies_to():
    assert fair_tuning.is_constrained("hybrid") and fair_tuning.is_constrained("mappo+shield")
    assert fair_tuning.is_constrained("mappo-lag") and not fair_tuning.is_constrained("qmix")
    # The protocol's seeds: 100-104, contiguous, for --first-seed.
    assert fair_tuning.validation_seeds(fair_analysis.load_protocol()[0]) == (100, 5)


def test_a_tiny_tuning_run_records_every_configuration_chooses_by_the_rule_and_resumes(tmp_path):
    protocol = tomllib.loads(fair_analysis.PROTOCOL.read_text())
    protocol["seeds"]["validation"] = [100, 101]
    protocol["tuning"]["tuned_rows"] = ["vdn"]
    protocol["tuning"]["configurations"] = {
        "vdn": [{}, {"algorithms": {"vdn": {"lr": 0.002}}}, {"algorithms": {"vdn": {"hidden": 16}}}]
    }
    path = tmp_path / "protocol.toml"
    path.write_text(tomli_w.dumps(protocol))
    kw = dict(TINY_KWARGS)
    size, n, cycles = kw.pop("size"), kw.pop("n_agents"), kw.pop("max_cycles")
    tiny = {
        "env": {"size": list(size), "n_agents": n, "max_cycles": cycles, "options": kw},
        "train": {"eval_every": 1, "eval_episodes": 1},
    }
    run = {
        "root": tmp_path / "tuning", "out": tmp_path / "fair", "protocol_path": path,
        "preset": "demo", "episodes": 2, "extra": tiny, "executor": "sequential",
        "eval_episodes": 1,
    }  # fmt: skip
    res = fair_tuning.tune(**run)
    saved = json.loads((tmp_path / "fair" / "tuning.json").read_text())
    row = saved["rows"]["vdn"]
    assert [c["index"] for c in row["configurations"]] == [0, 1, 2]
    assert all(c["complete"] and c["seeds"] == [100, 101] for c in row["configurations"])
    means = [c["mean_return"] for c in row["configurations"]]
    assert row["chosen"] == int(np.argmax(means)) and not row["constrained"]
    assert row["overrides"] == protocol["tuning"]["configurations"]["vdn"][row["chosen"]]
    assert saved["test_overrides"]["episodes"] == 2 and saved["protocol_sha256"]
    chosen = tomllib.loads((tmp_path / "fair" / "chosen.toml").read_text())
    assert chosen == row["overrides"]
    cfg1 = tmp_path / "tuning" / "vdn" / "config-1"
    assert "lr = 0.002" in (cfg1 / "runs" / "vdn" / "seed-100" / "config.toml").read_text()
    assert (cfg1 / "compare.json").is_file()
    for c in row["configurations"]:  # each mean is its runs' protocol return
        per_seed = json.loads(
            (tmp_path / "tuning" / "vdn" / f"config-{c['index']}" / "compare.json").read_text()
        )
        assert per_seed["values"]["vdn"]["return"] == pytest.approx(c["return"])
    # Rerun: every run is reused, the record is the same.
    again = fair_tuning.tune(**run)
    assert again["rows"]["vdn"]["configurations"] == res["rows"]["vdn"]["configurations"]
    statuses = [r["status"] for r in ResultsLog(cfg1 / RESULTS_FILE).read()]
    assert statuses == ["trained", "trained", "reused", "reused"]


def _record(rows: dict, sha: str, commit: str) -> dict:
    """A tuning record as :func:`fair_tuning.tune` writes it, for the given rows' choices."""
    protocol = fair_analysis.load_protocol()[0]
    for row, r in rows.items():
        r["configurations"] = [{"overrides": o} for o in protocol["tuning"]["configurations"][row]]
    return {
        "protocol_sha256": sha,
        "select_by": protocol["tuning"]["select_by"],
        "validation_seeds": [100, 101, 102, 103, 104],
        "preset": "paper",
        "test_overrides": None,
        "provenance": {"commit": commit},
        "rows": rows,
    }


def test_records_of_disjoint_rows_join_into_one_tuning_and_chosen_config(tmp_path):
    sha = fair_analysis.load_protocol()[1]
    hybrid = {"hybrid": {"chosen": 2, "overrides": {"neuro": {"lr": 0.003}}}}
    mappo = {"mappo": {"chosen": 2, "overrides": {"algorithms": {"mappo": {"lr": 0.0014}}}}}
    # The second record is of an earlier protocol revision whose mappo configurations are these.
    first, second = _record(hybrid, sha, "aaa"), _record(mappo, "0" * 64, "bbb")
    joined = fair_tuning.union([first, second], out=tmp_path)
    assert set(joined["rows"]) == {"hybrid", "mappo"} and joined["protocol_sha256"] == sha
    assert [s["provenance"]["commit"] for s in joined["sources"]] == ["aaa", "bbb"]
    assert joined["sources"][1]["protocol_sha256"] == "0" * 64
    chosen = tomllib.loads((tmp_path / fair_tuning.CHOSEN_FILE).read_text())
    run_rows = fair_analysis.load_protocol()[0]["rows"]["run"]
    assert chosen == fair_tuning.chosen_config({"rows": {**hybrid, **mappo}}, run_rows)
    assert chosen["algorithms"]["mappo-lag"] == {"lr": 0.0014}  # the derived row, as tune gives
    assert json.loads((tmp_path / "tuning.json").read_text())["rows"] == joined["rows"]
    with pytest.raises(ValueError, match="two records"):
        fair_tuning.union([first, first], out=tmp_path / "x")
    other = _record({"mappo": {"chosen": 0, "overrides": {}}}, sha, "ccc")
    other["rows"]["mappo"]["configurations"] = [{"overrides": {}}]  # tuned another way
    with pytest.raises(ValueError, match="other configurations"):
        fair_tuning.union([first, other], out=tmp_path / "x")
    with pytest.raises(ValueError, match="has preset"):
        fair_tuning.union([first, {**second, "preset": "demo"}], out=tmp_path / "x")
    assert not (tmp_path / "x").exists()


def test_the_union_command_refuses_a_bad_record_in_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(SystemExit) as stop:
        fair_tuning.main(["--union", str(bad), "--out", str(tmp_path / "out")])
    assert stop.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("fair_tuning --union:")
    assert not (tmp_path / "out").exists()
