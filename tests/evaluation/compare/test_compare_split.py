"""The protocol's split rows (issue 33 item 4) as ``qnm-hw compare`` rows."""

from __future__ import annotations

import json

import pytest

from qnm_hw.core.errors import ConfigError
from qnm_hw.evaluation.compare.runner import parse_algos, plan_tasks, split_variant

ROWS = "hybrid~split,hybrid~split+planner,hybrid~split+uniform-plans"


def test_the_split_rows_combine_the_split_with_each_plan_source(tmp_path, tiny):
    rows = parse_algos(ROWS)
    assert rows == ROWS.split(",")
    assert split_variant("hybrid~split+planner") == ("hybrid", ["split", "planner"])
    tasks = {t.algo: t.config for t in plan_tasks(rows, 1, tmp_path, episodes=1, overrides=tiny)}
    want = {
        "hybrid~split": "circuit",
        "hybrid~split+planner": "classical",  # the exact optimiser of the circuit's cost
        "hybrid~split+uniform-plans": "uniform",
    }
    for row, plans in want.items():
        q = tasks[row]["quantum"]
        assert (q["observation"], q["plans"], tasks[row]["algo"]) == ("split", plans, "hybrid")
    assert tasks["prior"]["quantum"]["observation"] == "full"  # the reference rows are untouched


def test_an_unknown_part_of_a_row_is_refused():
    with pytest.raises(ConfigError, match="unknown ablation 'splt'"):
        parse_algos("hybrid~splt+planner")


@pytest.mark.slow
def test_cli_compares_the_split_rows_on_the_tiny_forest(cli, tmp_path, tiny):
    import tomli_w

    # One demonstration episode, so the second trains the split network on its own actions.
    small = {"neuro": {"demo_episodes": 1, "pretrain_updates": 10, "n_hidden": 32}}
    config = tmp_path / "tiny.toml"
    config.write_bytes(tomli_w.dumps({**tiny, **small, "quantum": {"shots": 100}}).encode())
    out = tmp_path / "c"
    res = cli(
        "compare", "--algos", ROWS, "--seeds", "1", "--episodes", "2", "--eval-episodes", "1",
        "--jobs", "2", "--config", str(config), "--out", str(out),
    )  # fmt: skip
    assert res.code == 0, res.stderr
    data = json.loads((out / "compare.json").read_text())
    assert data["algos"] == [*ROWS.split(","), "random", "prior"]
    for row in ROWS.split(","):
        text = (out / "runs" / row / "seed-0" / "config.toml").read_text()
        assert 'observation = "split"' in text
        assert (out / "runs" / row / "seed-0" / "checkpoints" / "ep-000002").is_dir()
