"""SIGKILL during calibration and export: no half-written file, and a rerun completes."""

import os
import signal
import subprocess
import time

from qnm_hw.evaluation.bundle import load_bundle
from qnm_hw.hardware.records import load_record
from tests.conftest import QNM_HW, ROOT, kill_when, start_cli
from tests.runs.conftest import write_tiny


def _kill_at_line(args, needle):
    """Start the CLI and SIGKILL it the moment it prints ``needle`` (a state, not a time)."""
    proc = subprocess.Popen(
        [str(QNM_HW), *args],
        cwd=ROOT,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    for line in proc.stdout:
        if needle in line:
            proc.kill()
            break
    proc.wait(60)
    proc.stdout.close()
    return proc.returncode == -signal.SIGKILL


def test_killed_calibration_leaves_no_partial_record(cli, tmp_path):
    out = tmp_path / "rec.json"
    args = ("calibrate", "--quantum", "aer-noisy", "--job", "readout", "--out", str(out))
    # Killed as the job starts (the progress line printed just before it runs): no record,
    # no temp file.
    assert _kill_at_line(args, "calibration jobs: 1 job(s) to go")
    assert list(tmp_path.iterdir()) == []
    r = cli(*args)
    assert r.code == 0, r.stderr
    rec = load_record(out)
    # The rerun after the kill measures exactly what an uninterrupted run measures.
    ref = tmp_path / "ref" / "rec.json"
    assert cli(*args[:-1], str(ref)).code == 0
    assert rec.jobs.readout.results == load_record(ref).jobs.readout.results


def test_killed_export_leaves_no_partial_bundle(cli, tmp_path):
    run = tmp_path / "run"
    cfg = write_tiny(tmp_path / "tiny.toml", episodes=1)
    assert cli("train", "--config", str(cfg), "--out", str(run)).code == 0
    bundle = tmp_path / "bundle"
    # Killed the moment the bundle's temporary folder appears, i.e. mid-export.
    partial = lambda: any(p.name.startswith(".bundle.") for p in tmp_path.iterdir())  # noqa: E731
    kill_when(start_cli("export", "--run", str(run), "--out", str(bundle)), partial, "export")
    if bundle.exists():
        load_bundle(bundle)  # complete and verified, or absent
    if bundle.exists():  # the kill came too late: export again elsewhere to test the clean-up
        bundle = tmp_path / "bundle2"
    assert cli("export", "--run", str(run), "--out", str(bundle)).code == 0
    b = load_bundle(bundle)
    assert b.spec.n_in > 0
    leftovers = [p.name for p in tmp_path.iterdir() if p.name.startswith(f".{bundle.name}.")]
    assert leftovers == [], leftovers


def test_two_runs_into_one_directory_are_refused_not_interleaved(cli, tmp_path):
    cfg = write_tiny(tmp_path / "tiny.toml", episodes=3)
    out = tmp_path / "run"
    first = start_cli("train", "--config", str(cfg), "--out", str(out))
    try:
        # The config is written under the lock, so once it exists the first run holds the lock.
        while not (out / "config.toml").exists():
            assert first.poll() is None, "the first run ended before writing its config"
            time.sleep(0.01)
        second = cli("train", "--config", str(cfg), "--out", str(out))
        assert second.code == 2
        assert "in use by another qnm-hw process" in second.stderr or "already holds" in (
            second.stderr
        )
    finally:
        first.wait(300)
    assert first.returncode == 0
    import csv

    with open(out / "metrics.csv", newline="") as fh:
        assert [int(r["episode"]) for r in csv.DictReader(fh)] == [0, 1, 2]
