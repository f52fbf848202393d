"""The port's fit to other dynamics: the refractory choice by default, weight steps on request.

A port onto the Loihi emulator of a bundle trained on torch-lif takes the fit path. By default
it runs no weight steps (``DEFAULT_FINETUNE_STEPS``: none measured beat the untuned weights on
held-out decisions, docs/decisions/port-finetune-default.md): :func:`margin_finetune` is never
called and the report says so. ``finetune_steps`` (``port --finetune-steps N``) runs at most N.
"""

from __future__ import annotations

import pytest

from qnm_hw.core.errors import UserError
from qnm_hw.evaluation import port


@pytest.fixture
def short_fit(monkeypatch):
    """Fewer calibration episodes (no effect on what the fit does), and a log of fine-tunes."""
    monkeypatch.setattr(port, "CALIBRATION_EPISODES", 3)
    monkeypatch.setattr(port, "VALIDATION_EPISODES", 1)
    calls: list[dict] = []
    real = port.margin_finetune

    def logged(*args, **kwargs):
        calls.append(kwargs)
        return real(*args, **kwargs)

    monkeypatch.setattr(port, "margin_finetune", logged)
    return calls


def test_a_default_port_chooses_the_refractory_period_and_runs_no_weight_steps(
    bundle_copy, tmp_path, short_fit
):
    r = port.port_check(bundle_copy, "aer-statevector", "loihi-emu", episodes=1, out=tmp_path / "p")
    f = r.report["finetune"]
    assert short_fit == []  # margin_finetune never ran
    assert (f["iterations"], f["max_iterations"]) == (0, 0)
    assert set(f["refractory"]["fit_agreement"]) == {"2 ms", "1 ms"}
    va = f["validation_agreement"]
    assert va["fine_tuned"] == va["refractory_chosen"]  # no steps: the chosen period's score
    assert "no weight steps (`--finetune-steps 0`, the default" in r.markdown_path.read_text()


def test_finetune_steps_runs_at_most_that_many(bundle_copy, tmp_path, short_fit):
    r = port.port_check(
        bundle_copy,
        "aer-statevector",
        "loihi-emu",
        episodes=1,
        out=tmp_path / "p",
        finetune_steps=3,
    )
    f = r.report["finetune"]
    assert [c["iters"] for c in short_fit] == [3]
    assert f["max_iterations"] == 3 and 0 < f["iterations"] <= 3
    assert "steps widening the output spike margins" in r.markdown_path.read_text()


@pytest.mark.parametrize("steps", [-1, port.MAX_FINETUNE_STEPS + 1])
def test_out_of_range_finetune_steps_are_refused_before_any_work(bundle_copy, tmp_path, steps):
    with pytest.raises(UserError, match="--finetune-steps must be in 0.."):
        port.port_check(
            bundle_copy, "aer-statevector", "loihi-emu", out=tmp_path / "p", finetune_steps=steps
        )
    assert not (tmp_path / "p").exists()


def test_the_cli_refuses_negative_finetune_steps_in_one_line(bundle_copy, tmp_path, cli):
    from tests.conftest import assert_clean_user_error

    out = tmp_path / "p"
    r = cli(
        "port", "--bundle", str(bundle_copy), "--quantum", "aer-statevector", "--neuro",
        "loihi-emu", "--finetune-steps", "-1", "--out", str(out),
    )  # fmt: skip
    assert_clean_user_error(r, "--finetune-steps must be in 0..")
    assert not out.exists()
