"""The reproduction entry point: its plan parses, its dry run runs nothing, its runs resume.

The plan's ``qnm-hw`` commands are parsed by the CLI's own commands (flags, types) and their
rows checked against the registry; the resumable runner is exercised on real subprocesses
(cheap Python commands standing in for hours-long ones, the same code path).
"""

import importlib.util
import json
import subprocess
import sys

import pytest

from experiments import reproduce
from experiments.reproduce import Step, plan_lines, read_state, run_plan
from qnm_hw.evaluation.compare.runner import parse_algos
from tests.cli.matrix import commands
from tests.conftest import ROOT


def _all_steps() -> list[Step]:
    return [s for make in reproduce.TARGETS.values() for s in make()]


@pytest.mark.parametrize("target", sorted(reproduce.TARGETS))
def test_the_dry_run_prints_every_step_with_its_command_runtime_and_files(target, tmp_path):
    state = tmp_path / "state.json"
    r = subprocess.run(
        [sys.executable, "-m", "experiments.reproduce", target, "--dry-run", "--state", state],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    steps = reproduce.TARGETS[target]()
    assert r.stdout.splitlines()[0].startswith(f"reproduce {target}: {len(steps)} steps, about ")
    for step in steps:
        assert f"$ {step.command()}" in r.stdout
        assert f"{step.name} [to run, about " in r.stdout
        assert "writes " + ", ".join(step.artefacts) in r.stdout
    assert not state.exists()  # a dry run runs and records nothing


def test_the_paper_plan_is_the_documented_comparison_claims_and_ablations():
    names = [s.name for s in reproduce.paper_steps()]
    assert names == ["paper-compare", "paper-claims", "paper-ablations-runs", "paper-ablations"]
    compare = reproduce.paper_steps()[0].command()
    assert compare in " ".join((ROOT / "docs" / "claims.md").read_text().split())


def test_every_qnm_hw_command_of_the_plans_parses_and_names_known_rows():
    for step in _all_steps():
        if step.argv[0] != "qnm-hw":
            continue
        name, args = step.argv[1], list(step.argv[2:])
        ctx = commands()[name].make_context(name, args, resilient_parsing=False)
        assert parse_algos(ctx.params["algos"], ctx.params.get("ablate")), step.name


def test_every_python_step_is_a_module_of_the_repository():
    for step in _all_steps():
        if step.argv[0] == "python":
            assert step.argv[1] == "-m" and importlib.util.find_spec(step.argv[2]), step.name


def _append(log, word: str, code: int = 0) -> Step:
    """A real command: appends ``word`` to ``log``, then exits with ``code``."""
    script = f"open({str(log)!r}, 'a').write({word!r} + '\\n'); raise SystemExit({code})"
    return Step(word, ("python", "-c", script), 1, (str(log),), "test step")


def test_finished_steps_are_skipped_on_a_rerun(tmp_path):
    log, state = tmp_path / "log", tmp_path / "state.json"
    steps = [_append(log, "a"), _append(log, "b")]
    assert run_plan(steps, state) == 0
    assert run_plan(steps, state) == 0
    assert log.read_text().split() == ["a", "b"]
    assert set(read_state(state)) == {"a", "b"}
    assert "[done, about 1 min]" in "\n".join(plan_lines("t", steps, read_state(state)))


def test_a_failed_step_stops_the_plan_and_a_rerun_resumes_there(tmp_path):
    log, state = tmp_path / "log", tmp_path / "state.json"
    assert run_plan([_append(log, "a"), _append(log, "b", 3), _append(log, "c")], state) == 3
    assert log.read_text().split() == ["a", "b"]  # c never ran
    assert set(read_state(state)) == {"a"}  # the failed step is not recorded
    assert run_plan([_append(log, "a"), _append(log, "b"), _append(log, "c")], state) == 0
    assert log.read_text().split() == ["a", "b", "b", "c"]  # a skipped, b rerun, c run


def test_a_step_whose_command_changed_runs_again(tmp_path):
    log, state = tmp_path / "log", tmp_path / "state.json"
    assert run_plan([_append(log, "a")], state) == 0
    changed = Step("a", ("python", "-c", f"open({str(log)!r}, 'a').write('A\\n')"), 1, (), "x")
    assert run_plan([changed], state) == 0
    assert log.read_text().split() == ["a", "A"]
    assert json.loads(state.read_text())["done"]["a"] == changed.command()


def test_the_plan_counts_only_the_time_left():
    steps = [Step("x", ("python", "-V"), 120, (), "x"), Step("y", ("python", "-V"), 30, (), "y")]
    head = plan_lines("t", steps, {"x": "python -V"})[0]
    assert head == (
        "reproduce t: 2 steps, about 30 min left of 2.5 h from scratch (2 cores, 2 runs at a time)"
    )
