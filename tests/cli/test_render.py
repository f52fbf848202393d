"""Each command result renders itself (qnm_hw.cli.render): what it prints, picked by its type."""

import inspect
from pathlib import Path

import pytest

from qnm_hw.cli import render


def test_every_result_type_has_its_own_renderer():
    results = [
        cls
        for _, cls in inspect.getmembers(render, inspect.isclass)
        if issubclass(cls, render.Result) and cls is not render.Result
    ]
    assert len(results) >= 10
    for cls in results:
        assert not inspect.isabstract(cls), cls
        assert "render" in cls.__dict__, f"{cls.__name__} renders with another type's renderer"


def test_a_result_without_a_renderer_cannot_be_made():
    class NoRenderer(render.Result):
        pass

    with pytest.raises(TypeError, match="abstract"):
        NoRenderer()


def test_a_run_summary_prints_its_means_warning_and_folder(capsys):
    final = {"return": 1.23456, "violation_rate": 0.5, "failovers": 3.0, "not_listed": 9.0}
    render.show(render.RunSummary(Path("runs/x"), final, 2, 7, "warning: mostly the prior"))
    out = capsys.readouterr().out
    assert "final evaluation, mean of 2 episodes after training episode 7" in out
    assert "1.235" in out and "not_listed" not in out
    lines = out.rstrip().splitlines()
    assert lines[-2:] == ["warning: mostly the prior", "run folder: runs/x"]


def test_a_run_without_a_final_evaluation_prints_nothing(capsys):
    render.show(render.RunSummary(Path("runs/x"), {}, 0, 0, None))
    assert capsys.readouterr().out == ""


def test_a_condition_that_did_not_run_says_why(capsys):
    summary = {"return": {"mean": 2.0}, "violation_rate": {"mean": None}}
    result = {
        "algo": "hybrid",
        "episodes": 3,
        "nominal": {"summary": summary},
        "sweeps": [
            {"conditions": [{"label": "obs-noise:0.1", "status": "skipped", "reason": "no GPU"}]}
        ],
    }
    paths = {"md": Path("r.md"), "png": Path("r.png"), "json": Path("r.json")}
    render.show(render.Robustness(result, paths))
    out = capsys.readouterr().out
    assert "robustness of hybrid (3 episodes each)" in out
    assert "skipped: no GPU" in out and "n/a" in out
    assert out.rstrip().splitlines()[-1] == "summary: r.md  figure: r.png  numbers: r.json"


def test_progress_stats_reads_an_episodes_metrics():
    assert render.progress_stats({}) == ""
    line = render.progress_stats({"return": 1.0, "coverage": 0.25, "violation_rate": 0.0})
    assert line == "return 1.00  coverage 0.250  violations 0.000/step"
