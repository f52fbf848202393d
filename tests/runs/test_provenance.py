"""Every run records its making (issue 33's protocol): commit, library versions, config hash.

A comparison reads them back and flags a row whose runs were made on another commit.
"""

from __future__ import annotations

import json
import subprocess

from qnm_hw.core.config import load_config
from qnm_hw.core.provenance import config_sha256, source_commit
from qnm_hw.evaluation.compare.runner import _provenance_lines, comparison_provenance
from qnm_hw.runs import driver
from tests.conftest import ROOT

TINY = {"env": {"size": [12, 12, 5], "n_agents": 2, "max_cycles": 10}}


def _config(algo: str, out, episodes: int = 1):
    data = {**TINY, "algo": algo, "out": str(out), "train": {"episodes": episodes}}
    return load_config("demo", overrides=data)


def test_the_commit_is_this_checkout():
    head = subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True, check=True
    ).stdout.strip()
    assert source_commit()["commit"] == head


def test_a_run_records_commit_versions_config_hash_and_each_resume(tmp_path):
    run = driver.train(_config("random+shield", tmp_path / "run", episodes=1))
    prov = json.loads((run / "provenance.json").read_text())
    assert prov["algo"] == "random+shield" and prov["shielded"] is True and prov["seed"] == 0
    (s,) = prov["sessions"]
    assert s["commit"] == source_commit()["commit"] and s["resumed"] is False
    assert {"numpy", "torch", "qiskit"} <= set(s["library_versions"])
    saved = driver.load_run_config(run).model_dump(mode="json")
    assert s["config_sha256"] == config_sha256(saved)
    driver.train(_config("random+shield", tmp_path / "run", episodes=2), resume=True)
    later = json.loads((run / "provenance.json").read_text())["sessions"]
    assert len(later) == 2 and later[1]["resumed"] is True


def test_the_config_hash_ignores_the_folder_and_nothing_else():
    a = _config("mappo", "runs/a").model_dump(mode="json")
    b = _config("mappo", "runs/b").model_dump(mode="json")
    c = _config("mappo", "runs/a").model_copy(update={"seed": 1}).model_dump(mode="json")
    assert config_sha256(a) == config_sha256(b) != config_sha256(c)


def test_unshielded_and_shielded_rows_say_which_they_are():
    assert not driver.is_shielded(_config("mappo", "x"))
    assert driver.is_shielded(_config("mappo+shield", "x"))
    assert driver.is_shielded(_config("hybrid", "x"))  # its own [safety] shield
    off = load_config("demo", overrides={"algo": "hybrid", "safety": {"shield": False}})
    assert not driver.is_shielded(off)


def _fake_run(out, row: str, seed: int, commits: list[str]) -> None:
    d = out / "runs" / row / f"seed-{seed}"
    d.mkdir(parents=True)
    sessions = [{"commit": c, "resumed": i > 0} for i, c in enumerate(commits)]
    prov = {"algo": row, "seed": seed, "shielded": row.endswith("+shield"), "sessions": sessions}
    (d / "provenance.json").write_text(json.dumps(prov))


def test_a_comparison_flags_rows_made_on_another_commit(tmp_path):
    here = source_commit()["commit"]
    _fake_run(tmp_path, "mappo", 0, [here])
    _fake_run(tmp_path, "mappo", 1, [here])
    _fake_run(tmp_path, "qmix+shield", 0, [here])
    _fake_run(tmp_path, "qmix+shield", 1, [here, "0" * 40])  # resumed on another commit
    _fake_run(tmp_path, "random", 0, [here])  # seed 1 has no record
    prov = comparison_provenance(tmp_path, ["mappo", "qmix+shield", "random"], range(2))
    rows = prov["rows"]
    assert not rows["mappo"]["other_commit"] and rows["mappo"]["shielded"] == [False]
    assert rows["qmix+shield"]["other_commit"] and rows["qmix+shield"]["resumed_on"] == ["0" * 40]
    assert rows["qmix+shield"]["shielded"] == [True]
    assert rows["random"]["other_commit"] and rows["random"]["runs_without_provenance"] == 1
    text = "\n".join(_provenance_lines({"provenance": prov}))
    assert "**qmix+shield** (other commit:" in text and "0000000" in text
    assert "**random**" in text and "1 runs unrecorded" in text and "**mappo**" not in text
