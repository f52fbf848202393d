"""The new user's path through the real console script: help, run folders, progress, resume."""

from __future__ import annotations

import csv
import re
from pathlib import Path

import pytest

from tests.conftest import ROOT, assert_clean_user_error

COMMANDS = (
    "backends",
    "show-config",
    "run",
    "train",
    "evaluate",
    "resume",
    "report",
    "calibrate",
    "export",
    "port",
    "compare",
)

# A run small enough for a default-suite test: 2 agents, 8 steps, the random policy.
TINY = """\
algo = "random"
[env]
size = [16, 16, 4]
n_agents = 2
max_cycles = 8
[train]
episodes = 3
eval_every = 1
eval_episodes = 2
keep_checkpoints = 3
"""


@pytest.fixture
def tiny(tmp_path: Path) -> Path:
    path = tmp_path / "tiny.toml"
    path.write_text(TINY)
    return path


def test_version(cli):
    r = cli("--version")
    assert r.code == 0 and re.fullmatch(r"qnm-hw \d+\.\d+\.\d+\S*\n", r.stdout), r.stdout


@pytest.mark.parametrize("command", COMMANDS)
def test_help_has_no_type_placeholder_for_flags_and_keeps_long_names(cli, command):
    r = cli(command, "--help")
    assert r.code == 0, r.stderr
    assert "<bool>" not in r.stdout
    # Click wraps the help beside a long flag instead of cutting the flag's name.
    for flag in re.findall(r"--[a-z][a-z-]*", r.stdout):
        assert not flag.endswith("-"), flag
    if command == "port":
        assert "--max-violation-increase " in r.stdout


def test_help_texts_say_what_each_flag_is(cli):
    def option_help(command: str, flag: str) -> str:
        text = cli(command, "--help", env={"COLUMNS": "200"}).stdout
        block = text[text.index(f"  {flag} ") :]
        return " ".join(block.split("\n  --")[0].split())

    assert "Evaluation episodes" in option_help("evaluate", "--episodes")
    assert "Evaluation episodes" in option_help("port", "--episodes")
    assert "Training episodes" in option_help("run", "--episodes")
    assert "sequential" in option_help("compare", "--executor")
    assert "Record file" in option_help("calibrate", "--out")
    assert "runs/ALGO-QUANTUM-NEURO-sSEED-UTCTIME" in option_help("run", "--out")


def _header(path: Path) -> list[str]:
    with open(path, newline="") as fh:
        return next(csv.reader(fh))


def test_run_names_its_folder_and_logs_plain_lines_off_a_terminal(cli, tiny, tmp_path):
    r = cli("run", "--config", str(tiny), cwd=tmp_path)
    assert r.code == 0, r.stderr
    folder = re.search(r"run folder: (runs/\S+)", r.stderr).group(1)
    # The folder is printed before anything else, and says what ran and when (UTC).
    assert r.stderr.splitlines()[0] == f"run folder: {folder}"
    assert re.fullmatch(r"runs/random-aer-noisy-nengo-cpu-s0-\d{8}T\d{6}Z", folder), folder
    report = (tmp_path / folder / "report.md").read_text()
    # The figures say what they show: footprint coverage, evaluation mean with its CI.
    assert "Sensor-footprint coverage of the evaluation episode" in report
    assert "mean and 95% CI over 2 episodes" in report
    # stderr is a pipe here: one line per episode of each phase, each with a labelled ETA.
    for phase, total in (("training", 3), ("evaluation", 2), ("reporting", 3)):
        for k in range(1, total + 1):
            line = re.search(rf"^{phase}: \S.* {k}/{total} .*$", r.stderr, re.M)
            assert line is not None, (phase, k, r.stderr)
            assert "ETA" in line.group(0) and "elapsed" in line.group(0)
    assert "\r" not in r.stderr and "\x1b[" not in r.stderr
    # A second run with the same settings gets its own folder instead of failing.
    again = cli("train", "--config", str(tiny), "--seed", "1", cwd=tmp_path)
    assert again.code == 0, again.stderr
    assert len(list((tmp_path / "runs").iterdir())) == 2


def test_progress_is_a_labelled_bar_on_a_terminal(cli, tiny, tmp_path):
    r = cli(
        "train",
        "--config",
        str(tiny),
        "--out",
        "r",
        cwd=tmp_path,
        env={"TTY_COMPATIBLE": "1", "COLUMNS": "160"},
    )
    assert r.code == 0, r.stderr
    assert "\x1b[" in r.stderr  # drawn in place by rich
    assert "ETA" in r.stderr and "elapsed" in r.stderr and "episode" in r.stderr
    assert not re.search(r"^training: episode 1/3", r.stderr, re.M)


def test_resume_keeps_column_order_says_finished_and_rewinds(cli, tiny, tmp_path):
    run = tmp_path / "r"
    assert cli("train", "--config", str(tiny), "--out", str(run), cwd=tmp_path).code == 0
    header = _header(run / "metrics.csv")
    eval_header = _header(run / "eval.csv")
    assert header[:3] == ["episode", "return", "coverage"]
    # keep_checkpoints = 3 keeps all three.
    tags = sorted(p.name for p in (run / "checkpoints").iterdir() if p.is_dir())
    assert tags == ["ep-000001", "ep-000002", "ep-000003"]

    done = cli("resume", "--run", str(run), cwd=tmp_path)
    assert done.code == 0, done.stderr
    assert "had already finished (3/3 episodes)" in done.stderr
    # A trained run resumed is reported as `run` reports (the default), unless --no-report.
    assert (run / "report.md").is_file() and "report: " in done.stdout
    (run / "report.md").unlink()

    rewound = cli(
        "resume", "--run", str(run), "--checkpoint", "ep-000001", "--no-report", cwd=tmp_path
    )
    assert rewound.code == 0, rewound.stderr
    assert not (run / "report.md").exists() and "report: " not in rewound.stdout
    assert "resuming" in rewound.stderr and "after episode 1 of 3" in rewound.stderr
    assert re.search(r"^training: episode 3/3", rewound.stderr, re.M)
    # The rows restored from the checkpoint keep the columns' first order.
    assert _header(run / "metrics.csv") == header
    assert _header(run / "eval.csv") == eval_header

    ev = cli("evaluate", "--run", str(run), "--episodes", "2", cwd=tmp_path)
    assert ev.code == 0, ev.stderr
    assert re.search(r"^evaluation: episode 2/2 .*ETA", ev.stderr, re.M), ev.stderr

    missing = cli("resume", "--run", str(run), "--checkpoint", "ep-000009", cwd=tmp_path)
    assert_clean_user_error(missing, "no checkpoint 'ep-000009'", "ep-000003")


def test_replace_removes_only_the_runs_own_files(cli, tiny, tmp_path):
    run = tmp_path / "demo"
    assert cli("train", "--config", str(tiny), "--out", str(run), cwd=tmp_path).code == 0
    (run / "evaluations").mkdir()
    (run / "evaluations" / "aer-noisy+loihi-emu.csv").write_text("kept\n")
    (run / "notes.txt").write_text("mine\n")
    refused = cli("train", "--config", str(tiny), "--out", str(run), cwd=tmp_path)
    assert_clean_user_error(refused, "already holds a run", "--replace")

    r = cli("train", "--config", str(tiny), "--out", str(run), "--replace", "--seed", "5")
    assert r.code == 0, r.stderr
    assert "seed = 5" in (run / "config.toml").read_text()
    assert (run / "evaluations" / "aer-noisy+loihi-emu.csv").read_text() == "kept\n"
    assert (run / "notes.txt").read_text() == "mine\n"


def test_make_demo_replaces_its_own_run():
    makefile = (ROOT / "Makefile").read_text()
    demo = makefile[makefile.index("\ndemo:") :].split("\n\n")[0]
    assert "rm -rf" not in demo and "--out runs/demo --replace" in demo


def test_a_union_setting_says_what_it_accepts_in_one_line(cli, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[quantum]\nmitigation = "none"\n')
    r = cli("show-config", "--config", str(bad))
    assert_clean_user_error(
        r, "quantum.mitigation: must be a list of 'readout'/'m3'/'zne' or 'auto'"
    )
    assert "got 'none'" in r.stderr
    # pydantic's per-member wording does not leak.
    assert "valid list" not in r.stderr and "literal[" not in r.stderr.lower()


def test_backends_says_which_profile_file_it_loaded(cli, tmp_path):
    user = tmp_path / "profiles"
    user.mkdir()
    (user / "aer-noisy.toml").write_text(
        'name = "aer-noisy"\nkind = "quantum"\nimplementation = "aer"\n'
        'description = "my own aer-noisy"\n[options]\nmethod = "statevector"\n'
    )
    r = cli("backends", cwd=tmp_path, env={"QNM_HW_BACKENDS_PATH": str(user), "COLUMNS": "200"})
    assert r.code == 0, r.stderr
    rows = {ln.split()[1]: ln for ln in r.stdout.splitlines() if ln.startswith("│")}
    assert "profiles/aer-noisy.toml" in rows["aer-noisy"]  # the user's file shadows
    assert "shipped/aer-statevector.toml" in rows["aer-statevector"]
    assert "shipped/ibm-local.toml" in rows["ibm-local"]


def test_tensorboard_scalars_match_metrics_csv(cli, tiny, tmp_path):
    event_accumulator = pytest.importorskip(
        "tensorboard.backend.event_processing.event_accumulator"
    )
    run = tmp_path / "tb"
    r = cli("train", "--config", str(tiny), "--out", str(run), "--tensorboard", cwd=tmp_path)
    assert r.code == 0, r.stderr
    acc = event_accumulator.EventAccumulator(str(run / "tensorboard"))
    acc.Reload()
    with open(run / "metrics.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    events = acc.Scalars("train/return")
    assert [e.step for e in events] == list(range(1, len(rows) + 1))
    assert [e.value for e in events] == pytest.approx([float(row["return"]) for row in rows])
    with open(run / "eval.csv", newline="") as fh:
        evals = list(csv.DictReader(fh))
    means = {}
    for row in evals:
        means.setdefault(int(row["after_episode"]), []).append(float(row["coverage"]))
    got = {e.step: e.value for e in acc.Scalars("eval/coverage")}
    assert got == pytest.approx({k: sum(v) / len(v) for k, v in means.items()})
    assert "tensorboard = true" in (run / "config.toml").read_text()  # a resume keeps it


def test_bare_command_prints_help_and_exits_0(cli):
    r = cli()
    assert r.code == 0 and r.stderr == ""
    assert r.stdout.startswith("Usage: qnm-hw") and "--version" in r.stdout
