"""A `compare` SIGKILLed mid-sweep and rerun ends with the numbers of an uninterrupted one."""

from __future__ import annotations

import json

import pytest
import tomli_w

from qnm_hw.evaluation.compare.runner import METRICS, RESULTS_FILE, run_comparison
from tests.conftest import kill_when, run_cli, start_cli

#: Wall-clock quantities differ between any two runs; every other number must be equal.
_WALL_CLOCK = {"latency_ms"}


def _records(folder):
    path = folder / RESULTS_FILE
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line]


@pytest.mark.slow
def test_killed_sweep_resumes_to_the_uninterrupted_result(tmp_path, tiny):
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(tomli_w.dumps({**tiny, "train": {**tiny["train"], "episodes": 3}}))
    args = ["compare", "--algos", "vdn", "--seeds", "2", "--config", str(cfg)]
    args += ["--jobs", "2", "--eval-episodes", "2"]
    killed = tmp_path / "killed"
    proc = start_cli(*args, "--out", str(killed))
    # The state: one run finished and logged; the other worker is inside its run.
    assert kill_when(proc, lambda: len(_records(killed)) >= 1, "a run in results.jsonl")
    first = _records(killed)
    result = run_cli(*args, "--out", str(killed))
    assert result.code == 0, result.stderr
    again = _records(killed)[len(first) :]
    finished_before = {(r["algo"], r["seed"]) for r in first}
    for r in again:  # finished runs are reused, never trained again
        if (r["algo"], r["seed"]) in finished_before:
            assert r["status"] == "reused", r
    assert {(r["algo"], r["seed"]) for r in first + again} == {
        (a, k) for a in ("vdn", "random", "prior") for k in range(2)
    }
    saved = json.loads((killed / "compare.json").read_text())
    assert all("pid" not in r and not r["out"].startswith("/") for r in saved["runs"])

    run_comparison(
        ["vdn"],
        2,
        tmp_path / "straight",
        preset=None,
        config_file=cfg,
        executor="local",
        jobs=2,
        eval_episodes=2,
    )
    straight = json.loads((tmp_path / "straight" / "compare.json").read_text())
    assert straight["algos"] == saved["algos"]
    for m in METRICS:
        if m.key not in _WALL_CLOCK:
            for algo in straight["algos"]:
                assert saved["values"][algo][m.key] == straight["values"][algo][m.key], (algo, m)
