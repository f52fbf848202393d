"""The real ``qnm-hw compare`` and ``qnm-hw run --algo`` console commands."""

from __future__ import annotations

import json
import re

import pytest


def assert_clean_user_error(res, needle):
    """Exit code 2, one line on stderr naming the problem, no traceback."""
    assert res.code == 2, (res.code, res.stdout, res.stderr)
    assert "Traceback" not in res.stderr + res.stdout
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, res.stderr
    assert needle.lower() in lines[0].lower(), lines[0]


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--algos", "hybrid,qmixx"], "qmixx"),
        (["--algos", ","], "--algos"),
        (["--seeds", "0"], "--seeds"),
        (["--executor", "slurm"], "executor"),
        (["--jobs", "0"], "--jobs"),
    ],
)
def test_bad_input_is_one_line_exit_2(cli, tmp_path, args, needle):
    res = cli("compare", *args, "--out", str(tmp_path / "c"))
    assert_clean_user_error(res, needle)
    assert not (tmp_path / "c").exists()


def test_compare_command_runs_and_reports(cli, tmp_path):
    out = tmp_path / "c"
    res = cli(
        "compare",
        "--algos",
        "random",
        "--seeds",
        "2",
        "--episodes",
        "1",
        "--jobs",
        "2",
        "--out",
        str(out),
    )
    assert res.code == 0, res.stderr
    assert "compare.md" in res.stdout
    # Off a terminal, the overall progress is one line per finished run, with a labelled ETA.
    assert "comparison: 4 run(s) to go" in res.stderr
    for k in range(1, 5):
        assert re.search(rf"^comparison: run {k}/4  last: .* \(elapsed .*ETA", res.stderr, re.M)
    data = json.loads((out / "compare.json").read_text())
    assert data["algos"] == ["random", "prior"] and data["seeds"] == 2
    assert sorted(p.name for p in (out / "runs").iterdir()) == ["prior", "random"]


@pytest.mark.parametrize(
    "algo",
    # One learner in the default suite (check_algorithm covers them all); the rest are slow.
    [
        "vdn",
        *(
            pytest.param(a, marks=pytest.mark.slow)
            for a in ("qmix", "vdn-snn", "vdn-dqn", "mappo", "maddpg")
        ),
    ],
)
def test_run_algo_on_the_demo_preset(cli, tmp_path, algo):
    res = cli("run", "--algo", algo, "--episodes", "1", "--out", str(tmp_path / algo))
    assert res.code == 0, res.stderr
    assert (tmp_path / algo / "report.md").is_file()
    assert (tmp_path / algo / "checkpoints" / "ep-000001").is_dir()
