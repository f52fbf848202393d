"""What a run prints, eval.csv and report.md give one set of numbers, and say which episodes."""

import csv
import re

import numpy as np

from tests.runs.conftest import TINY_TOML


def test_printed_report_and_csv_agree_on_the_final_evaluation(cli, tmp_path):
    cfg = tmp_path / "tiny.toml"
    text = TINY_TOML.format(quantum="aer-statevector", neuro="torch-lif", episodes=2)
    cfg.write_text(
        text.replace("eval_episodes = 1", "eval_episodes = 3").replace(
            "max_cycles = 20", "max_cycles = 8"
        )
    )
    r = cli("run", "--config", str(cfg), "--out", str(tmp_path / "run"))
    assert r.code == 0, r.stderr
    with (tmp_path / "run" / "eval.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    final = [row for row in rows if row["after_episode"] == rows[-1]["after_episode"]]
    assert len(final) == 3
    mean = {k: np.mean([float(row[k]) for row in final]) for k in ("return", "coverage")}
    assert "mean of 3 episodes after training episode 2" in r.stdout
    printed = float(re.search(r"│ return\s+│ (\S+)", r.stdout).group(1))
    assert printed == float(f"{mean['return']:.4g}")
    report = (tmp_path / "run" / "report.md").read_text()
    assert "| final evaluation (mean of 3 after episode 2) |" in report
    line = next(ln for ln in report.splitlines() if ln.startswith("| mean return per agent"))
    assert float(line.split("|")[-2]) == float(f"{mean['return']:.4g}")
    coverage = next(ln for ln in report.splitlines() if ln.startswith("| coverage fraction"))
    assert float(coverage.split("|")[-2]) == float(f"{mean['coverage']:.4g}")
    kl = next(ln for ln in report.splitlines() if ln.startswith("| KL("))
    assert kl.count(" | ") == 3 and "\\|\\|" in kl  # the label's || escaped: 4 cells


def test_a_run_of_demonstrations_only_says_so_before_it_starts(cli, tmp_path):
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(TINY_TOML.format(quantum="aer-statevector", neuro="torch-lif", episodes=1))
    r = cli("train", "--config", str(cfg), "--out", str(tmp_path / "run"))
    assert r.code == 0, r.stderr
    note = [ln for ln in (r.stdout + r.stderr).splitlines() if ln.startswith("note:")]
    assert len(note) == 1 and "demonstrations" in note[0] and "--episodes above 1" in note[0]
    r = cli("show-config", "--config", str(cfg), "--episodes", "2")
    assert r.code == 0
