"""bench.common / bench.__main__: every result file says when, where and under what load."""

import datetime
import json
import subprocess

from bench import __main__ as summary
from bench import common


def test_save_result_records_the_commit_date_and_load(tmp_path, monkeypatch):
    head = subprocess.run(
        ["git", "-C", str(common.RESULTS.parent), "rev-parse", "--short=7", "HEAD"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    at = common.measured()
    assert at["commit"].startswith(head)  # "-dirty" appended for a changed tree
    assert at["date"] == datetime.date.today().isoformat() and at["load_1min"] >= 0
    monkeypatch.setattr(common, "RESULTS", tmp_path / "results")
    (tmp_path / "results").mkdir()
    path = common.save_result("x", [{"case": "c", "ours": 1.0}])
    saved = json.loads(path.read_text())
    assert saved["measured"]["commit"] == ""  # outside a repository: recorded as unknown
    assert saved["rows"] == [{"case": "c", "ours": 1.0}]


def test_summary_names_each_files_measurement_or_its_last_commit(tmp_path):
    new = tmp_path / "new.json"
    at = {"commit": "abc1234", "date": "2026-12-16", "load_1min": 3.5}
    new.write_text(json.dumps({"name": "new", "measured": at, "rows": []}))
    assert summary._measured(new) == "new at abc1234 on 2026-12-16, load 3.5"
    old = tmp_path / "old.json"  # outside the repository: no commit to name
    old.write_text(json.dumps({"name": "old", "rows": []}))
    assert summary._measured(old) == "old committed in an unknown commit"
    shipped = sorted(common.RESULTS.glob("*.json"))[0]  # saved before dates were recorded
    assert " on 20" in summary._measured(shipped)


def test_dirty_means_changed_code_not_rewritten_results_or_readme(tmp_path, monkeypatch):
    def run(*args):
        subprocess.run(["git", "-C", str(tmp_path), *args], check=True, capture_output=True)

    (tmp_path / "bench" / "results").mkdir(parents=True)
    for name in ("code.py", "README.md", "bench/results/x.json"):
        (tmp_path / name).write_text("0\n")
    run("init", "-q")
    run("add", "-A")
    run("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "-m", "c")
    monkeypatch.setattr(common, "RESULTS", tmp_path / "bench" / "results")
    (tmp_path / "README.md").write_text("1\n")
    (tmp_path / "bench" / "results" / "x.json").write_text("1\n")
    assert not common.measured()["commit"].endswith("-dirty")
    (tmp_path / "code.py").write_text("1\n")
    assert common.measured()["commit"].endswith("-dirty")
