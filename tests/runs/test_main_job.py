"""The main job through the real console script on tiny settings."""

import csv
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from safetensors.numpy import load_file

from qnm_hw.runs.directory import RunDirectory
from tests.conftest import assert_clean_user_error, kill_when, start_cli

FIGURES = (
    "kl_divergence.png",
    "safety_violations.png",
    "spike_entropy.png",
    "trajectories.png",
    "coverage_heatmap.png",
    "spike_raster.png",
    "training_curve.png",
)


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _without_wall_clock(rows):
    return [
        {k: v for k, v in r.items() if not (k.endswith("_time_s") or k.endswith("_latency_ms"))}
        for r in rows
    ]


def test_run_writes_the_whole_run_directory(cli, tiny_config, tmp_path):
    out = tmp_path / "run"
    r = cli("run", "--config", str(tiny_config(episodes=2)), "--out", str(out), "--seed", "3")
    assert r.code == 0, r.stderr
    for name in (
        "config.toml",
        "metrics.csv",
        "eval.csv",
        "trace.npz",
        "report.md",
        "causal_graph.json",
    ):
        assert (out / name).is_file(), name
    for fig in FIGURES + ("causal_graph.png",):
        data = (out / "figures" / fig).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n", fig
        assert (out / "figures" / fig).with_suffix(".pdf").read_bytes()[:5] == b"%PDF-", fig
    rows = _rows(out / "metrics.csv")
    assert [int(r["episode"]) for r in rows] == [0, 1]
    for key in (
        "return",
        "coverage",
        "violation_rate",
        "kl",
        "spike_entropy",
        "js_diversity",
        "mutual_info",
        "shots",
        "failovers",
        "guard_interventions",
        "lagrange",
        "energy_per_decision_j",
        "quantum_latency_ms",
        "neuro_latency_ms",
    ):
        assert key in rows[0], key
    assert float(rows[0]["shots"]) > 0
    report = (out / "report.md").read_text()
    assert "KL(pi_quantum \\|\\| pi_prior)" in report and "figures/trajectories.png" in report
    with np.load(out / "trace.npz", allow_pickle=False) as tr:
        assert tr["z_probs"].shape[-1] == 64 and tr["actions"].shape[1] == 2
        np.testing.assert_allclose(tr["z_probs"].sum(-1), 1.0, atol=1e-4)
        assert tr["interventions"].dtype.kind == "i"
    # The report is regenerated from the directory alone.
    (out / "report.md").unlink()
    assert cli("report", "--run", str(out)).code == 0
    assert (out / "report.md").is_file()


@pytest.mark.slow
def test_second_run_into_the_same_directory_is_refused(cli, tiny_config, tmp_path):
    out = tmp_path / "run"
    cfg = str(tiny_config(episodes=1))
    assert cli("train", "--config", cfg, "--out", str(out)).code == 0
    assert_clean_user_error(cli("train", "--config", cfg, "--out", str(out)), "already holds a run")


@pytest.mark.slow
def test_evaluate_on_other_backends(cli, tiny_config, tmp_path):
    out = tmp_path / "run"
    assert cli("train", "--config", str(tiny_config(episodes=1)), "--out", str(out)).code == 0
    r = cli("evaluate", "--run", str(out), "--neuro", "nengo-cpu", "--quantum", "aer-noisy")
    assert r.code == 0, r.stderr
    rows = _rows(out / "evaluations" / "aer-noisy+nengo-cpu.csv")
    assert len(rows) == 1 and 0.0 <= float(rows[0]["coverage"]) <= 1.0
    r = cli("evaluate", "--run", str(out), "--no-safety")
    assert r.code == 0, r.stderr
    off = _rows(out / "evaluations" / "aer-statevector+torch-lif-nosafety.csv")
    assert float(off[0]["guard_interventions"]) == 0.0 and float(off[0]["fusion_overrides"]) == 0.0


def test_evaluate_bad_run_dir(cli, tmp_path):
    assert_clean_user_error(cli("evaluate", "--run", str(tmp_path)), "not a run directory")


def _ckpt(run: Path, episode: int) -> Callable[[], bool]:
    return lambda: (run / "checkpoints" / f"ep-{episode:06d}").is_dir()


def test_sigkill_then_resume_ends_identical(cli, tiny_config, tmp_path):
    cfg = tiny_config(episodes=4)
    ref = tmp_path / "ref"
    assert cli("train", "--config", str(cfg), "--out", str(ref)).code == 0
    killed = tmp_path / "killed"
    # Kill at states, not times: during start-up (the config just written, the simulators not
    # yet built), right after the first checkpoint, and mid-way through the third episode.
    states = [
        (lambda: (killed / "config.toml").exists(), "config.toml written"),
        (_ckpt(killed, 1), "first checkpoint"),
        (_ckpt(killed, 2), "second checkpoint"),
    ]
    for i, (state, what) in enumerate(states):
        args = ("train", "--config", str(cfg), "--out", str(killed))
        proc = start_cli(*(args if i == 0 else ("resume", "--run", str(killed))))
        assert kill_when(proc, state, what), f"the run ended before: {what}"
        # Whatever the moment, every file present is complete: CSVs parse, checkpoints verify.
        if (killed / "metrics.csv").exists():
            _rows(killed / "metrics.csv")
        for tag in RunDirectory(killed).checkpoint_tags():
            RunDirectory(killed).verify_checkpoint(tag)
        assert (killed / "config.toml").exists()
    r = cli("resume", "--run", str(killed), "--no-report")  # compared with a `train`
    assert r.code == 0, r.stderr
    assert _without_wall_clock(_rows(killed / "metrics.csv")) == _without_wall_clock(
        _rows(ref / "metrics.csv")
    )
    assert _without_wall_clock(_rows(killed / "eval.csv")) == _without_wall_clock(
        _rows(ref / "eval.csv")
    )
    a = load_file(str(ref / "checkpoints" / "ep-000004" / "tensors.safetensors"))
    b = load_file(str(killed / "checkpoints" / "ep-000004" / "tensors.safetensors"))
    assert a.keys() == b.keys()
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def test_failed_start_leaves_nothing(cli, tmp_path):
    out = tmp_path / "new" / "run"
    r = cli("run", "--neuro", "loihi", "--out", str(out))
    assert r.code == 2
    assert not out.exists()


@pytest.mark.parametrize(
    "args,needle",
    [
        (("run", "--quantum", "warp"), "unknown backend 'warp'"),
        (("run", "--neuro", "aer-noisy"), "is a quantum backend"),
        (("run", "--algo", "nope"), "unknown algorithm 'nope'"),
        (("run", "--neuro", "loihi"), "NxSDK"),
    ],
)
def test_run_bad_backends(cli, tmp_path, args, needle):
    assert_clean_user_error(cli(*args, "--out", str(tmp_path / "x")), needle)
