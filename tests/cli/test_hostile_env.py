"""Hostile environments through the real CLI: signals, special files, bombs, OS errors.

Every case here is one the platform must answer with one line and a defined exit code, never a
traceback, a hang, an unbounded read, or a half-written file. Kill and signal tests wait for a
state of the files (a checkpoint exists, a line was printed), never for a number of seconds.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import tempfile
from pathlib import Path

import pytest

from qnm_hw.core.atomic import read_regular, write_json_atomic
from qnm_hw.core.errors import FileFormatError
from qnm_hw.runs.directory import RunDirectory
from tests.conftest import assert_clean_user_error, kill_when, start_cli
from tests.fuzz_mutations import FUZZ_CASES
from tests.runs.conftest import write_tiny


def _hostile(kind: str) -> None:
    FUZZ_CASES[f"hostile environment: {kind}"] += 1


def _interrupted(log: Path, code: int, sig: int, hint: str) -> None:
    text = log.read_text()
    assert "Traceback" not in text, text
    lines = [ln for ln in text.splitlines() if ln.startswith("qnm-hw:")]
    assert len(lines) == 1 and "interrupted" in lines[0], text
    assert hint in lines[0], lines[0]
    assert code == 128 + sig, (code, text)


# ----------------------------------------------------------------------------- interrupts
@pytest.mark.parametrize(
    ("sig", "command"),
    # SIGTERM takes the same path as SIGINT; `make test-slow` runs it (12 s).
    [(signal.SIGINT, "train"), pytest.param(signal.SIGTERM, "run", marks=pytest.mark.slow)],
)
def test_signal_during_training_exits_with_a_resume_hint(cli, tmp_path, sig, command):
    _hostile("signals")
    cfg = write_tiny(tmp_path / "tiny.toml", episodes=4)
    out, log = tmp_path / "run", tmp_path / "log"
    proc = start_cli(command, "--config", str(cfg), "--out", str(out), log=log)
    latest = out / "checkpoints" / "LATEST"
    assert kill_when(proc, latest.exists, "first checkpoint", sig=sig), log.read_text()
    _interrupted(log, proc.returncode, sig, f"resume with qnm-hw resume --run {out}")
    rd = RunDirectory(out)
    tag = rd.checkpoint_tags()[-1]
    rd.verify_checkpoint(tag)  # the last checkpoint is valid
    assert not list((out / "checkpoints").glob("*.tmp*"))
    # The lock died with the process and the hint works: resume completes the run.
    r = cli("resume", "--run", str(out), "--no-report")
    assert r.code == 0, r.stderr
    assert rd.checkpoint_tags()[-1] == "ep-000004"


@pytest.mark.slow  # open: a SIGTERM landing inside a long Aer call was seen to take > 300 s to exit
def test_sigterm_during_calibration_writes_no_record(tmp_path):
    _hostile("signals")
    out, log = tmp_path / "rec.json", tmp_path / "log"
    # Every quantum job (tens of seconds): the signal lands while they run, once they started.
    args = ("calibrate", "--quantum", "aer-noisy", "--job", "all", "--out", str(out))
    proc = start_cli(*args, log=log)
    running = lambda: "job(s) to go" in log.read_text()  # noqa: E731
    assert kill_when(proc, running, "calibration job started", sig=signal.SIGTERM)
    _interrupted(log, proc.returncode, signal.SIGTERM, "no record was written")
    assert not out.exists() and not list(tmp_path.glob(".rec.json.*"))


@pytest.mark.slow
def test_sigint_during_export_and_port_leave_nothing_half_written(cli, tmp_path):
    _hostile("signals")
    run = tmp_path / "run"
    cfg = write_tiny(tmp_path / "tiny.toml", episodes=1)
    assert cli("train", "--config", str(cfg), "--out", str(run)).code == 0
    bundle, log = tmp_path / "bundle", tmp_path / "log"
    proc = start_cli("export", "--run", str(run), "--out", str(bundle), log=log)
    partial = lambda: any(p.name.startswith(".bundle.") for p in tmp_path.iterdir())  # noqa: E731
    if kill_when(proc, partial, "export's temporary folder", sig=signal.SIGINT):
        if proc.returncode != 0:  # the signal may land after the rename: then it completed
            _interrupted(log, proc.returncode, signal.SIGINT, "no bundle was written")
            assert not bundle.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".bundle.")]


@pytest.mark.slow
def test_sigterm_during_compare_stops_the_workers_and_says_how_to_continue(cli, tmp_path):
    _hostile("signals")
    out, log = tmp_path / "cmp", tmp_path / "log"
    proc = start_cli(
        "compare", "--algos", "vdn", "--seeds", "2", "--episodes", "3", "--jobs", "2",
        "--out", str(out), log=log,
    )  # fmt: skip
    first = lambda: any(out.glob("runs/*/*/checkpoints/LATEST"))  # noqa: E731
    assert kill_when(proc, first, "a first checkpoint of a compared run", sig=signal.SIGTERM)
    _interrupted(log, proc.returncode, signal.SIGTERM, f"--out {out} again")
    # The workers are gone (their run locks released): the same command finishes the runs.
    r = cli("compare", "--algos", "vdn", "--seeds", "2", "--episodes", "3", "--out", str(out))
    assert r.code == 0, r.stderr


# ------------------------------------------------------------------ special files as inputs
def _special(kind: str, folder: Path) -> Path:
    if kind == "fifo":
        path = folder / "fifo.toml"
        os.mkfifo(path)
    elif kind == "socket":
        path = folder / "sock.toml"
        with socket.socket(socket.AF_UNIX) as s:
            s.bind(str(path))  # the socket file stays after the socket is closed
    elif kind == "folder":
        path = folder / "dir.toml"
        path.mkdir()
    else:
        path = Path("/dev/zero")
    return path


SPECIAL = ["fifo", "/dev/zero", "folder", "socket"]
_NEEDLE = {"fifo": "FIFO", "/dev/zero": "character device", "folder": "folder", "socket": "socket"}


@pytest.mark.parametrize("kind", SPECIAL)
def test_special_files_as_config_are_refused_by_the_cli(cli, tmp_path, kind):
    _hostile("special files")
    path = _special(kind, tmp_path)
    r = cli("show-config", "--config", str(path), timeout=120)  # a FIFO read would hang
    assert_clean_user_error(r, _NEEDLE[kind], "not a regular file")


def test_special_files_as_profile_and_run_config_are_refused(cli, tmp_path):
    _hostile("special files")
    fifo = _special("fifo", tmp_path)
    cfg = write_tiny(tmp_path / "tiny.toml", episodes=1)
    r = cli("train", "--config", str(cfg), "--quantum", str(fifo), "--out", str(tmp_path / "o"))
    assert_clean_user_error(r, "FIFO", "backend profile")
    assert not (tmp_path / "o").exists()
    run = tmp_path / "run"
    run.mkdir()
    os.symlink("/dev/zero", run / "config.toml")
    assert_clean_user_error(cli("resume", "--run", str(run), timeout=120), "character device")


@pytest.mark.parametrize("kind", SPECIAL)
def test_every_reader_refuses_special_files_and_bounds_while_reading(tmp_path, kind):
    """The shared reader behind every input (config, profile, record, bundle, NIR, checkpoint)."""
    from qnm_hw.core.config import read_config_file
    from qnm_hw.core.registry import load_profile
    from qnm_hw.hardware.neuromorphic.nir_io import read_spec
    from qnm_hw.hardware.records import read_record

    path = _special(kind, tmp_path)
    readers = {
        "config": lambda p: read_config_file(p),
        "profile": lambda p: load_profile(str(p) if str(p).endswith(".toml") else f"{p}/x.toml"),
        "record": lambda p: read_record(p),
        "nir": lambda p: read_spec(p),
    }
    for name, reader in readers.items():
        _hostile("special files")
        with pytest.raises(Exception) as info:  # noqa: PT011 - the type is checked below
            reader(path)
        assert "UserError" in [c.__name__ for c in type(info.value).__mro__], (name, info.value)
        assert "\n" not in str(info.value)


def test_the_size_bound_holds_while_reading_not_by_stat():
    # /proc files stat as 0 bytes and still have content: a stat check alone lets them through.
    assert Path("/proc/self/maps").stat().st_size == 0
    with pytest.raises(FileFormatError, match="larger than the 64 bytes limit"):
        read_regular("/proc/self/maps", 64, "file")
    assert read_regular("/proc/self/maps", 1 << 24)  # and it is read when under the bound


def test_an_npz_bomb_is_refused_before_inflating():
    """trace.npz is written compressed; its reader bounds the declared sizes, not the file's."""
    import io

    import numpy as np

    from qnm_hw.core.atomic import load_npz_bytes

    _hostile("decompression bombs")
    buf = io.BytesIO()
    np.savez_compressed(buf, a=np.zeros(16 << 20, dtype=np.uint8))  # 16 MiB in ~16 KB
    data = buf.getvalue()
    assert len(data) < 1 << 20
    with pytest.raises(FileFormatError, match="over the 1 MiB limit"):
        load_npz_bytes(data, 1 << 20, "trace.npz")
    assert load_npz_bytes(data, 32 << 20, "trace.npz")["a"].shape == (16 << 20,)


# ------------------------------------------------------------------------ run directories
@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    """A tiny finished run (trained in-process once; tests copy it)."""
    from qnm_hw.core.config import load_config
    from qnm_hw.runs import driver as runs

    folder = tmp_path_factory.mktemp("hostile-run")
    cfg = load_config(
        config_file=write_tiny(folder / "tiny.toml", episodes=2),
        overrides={"out": str(folder / "run")},
    )
    return runs.train(cfg)


@pytest.fixture
def run_copy(finished_run, tmp_path):
    dst = tmp_path / "run"
    shutil.copytree(finished_run, dst)
    (dst / ".lock").unlink(missing_ok=True)
    return dst


def test_a_lock_that_is_a_symlink_is_refused_never_followed(cli, run_copy, tmp_path):
    _hostile("run directories")
    victim = tmp_path / "precious.txt"
    victim.write_text("keep me")
    os.symlink(victim, run_copy / ".lock")
    r = cli("resume", "--run", str(run_copy))
    _clean_error_after_progress(r, "symbolic link", ".lock")
    assert victim.read_text() == "keep me"
    (run_copy / ".lock").unlink()
    os.mkfifo(run_copy / ".lock")
    assert_clean_user_error(cli("evaluate", "--run", str(run_copy)), "not a plain file")


def _rehash(folder: Path) -> None:
    import hashlib

    manifest = json.loads((folder / "MANIFEST.json").read_text())
    for name in manifest["sha256"]:
        manifest["sha256"][name] = hashlib.sha256((folder / name).read_bytes()).hexdigest()
    write_json_atomic(folder / "MANIFEST.json", manifest)


def test_resume_refuses_when_no_checkpoint_verifies_and_restart_is_explicit(cli, run_copy):
    _hostile("run directories")
    (run_copy / "config.toml").write_text(
        (run_copy / "config.toml").read_text().replace("episodes = 2", "episodes = 3")
    )
    for tag in RunDirectory(run_copy).checkpoint_tags():
        p = run_copy / "checkpoints" / tag / "arrays.npz"
        p.write_bytes(p.read_bytes()[:-10])
    metrics = (run_copy / "metrics.csv").read_bytes()
    r = cli("resume", "--run", str(run_copy))
    assert_clean_user_error(r, "none of its 2 checkpoints verifies", "--restart")
    assert (run_copy / "metrics.csv").read_bytes() == metrics  # nothing rewritten
    r = cli("resume", "--run", str(run_copy), "--restart", "--no-report")
    assert r.code == 0, r.stderr
    assert RunDirectory(run_copy).checkpoint_tags() == ["ep-000002", "ep-000003"]


@pytest.mark.parametrize("command", ["resume", "evaluate", "export"])
def test_a_checkpoint_that_verifies_but_lacks_a_key_is_one_line(cli, run_copy, tmp_path, command):
    _hostile("run directories")
    rd = RunDirectory(run_copy)
    for tag in rd.checkpoint_tags():
        folder = rd.ckpt_dir / tag
        state = json.loads((folder / "state.json").read_text())
        del state["runner"]
        (folder / "state.json").write_text(json.dumps(state))
        _rehash(folder)
        rd.verify_checkpoint(tag)  # it verifies
    args = {"resume": (), "evaluate": (), "export": ("--out", str(tmp_path / "b"))}[command]
    r = cli(command, "--run", str(run_copy), *args)
    _clean_error_after_progress(r, "verifies but lacks 'runner'")


# ------------------------------------------------------------------------------- OS errors
def test_out_naming_a_file_or_a_too_long_name(cli, tmp_path):
    _hostile("OS errors")
    cfg = write_tiny(tmp_path / "tiny.toml", episodes=1)
    a_file = tmp_path / "file"
    a_file.write_text("x")
    assert_clean_user_error(cli("train", "--config", str(cfg), "--out", str(a_file)), "is a file")
    long = tmp_path / ("n" * 300)
    r = cli("train", "--config", str(cfg), "--out", str(long))
    assert_clean_user_error(r, "File name too long", "ENAMETOOLONG")
    rec = tmp_path / "sub" / ("r" * 300 + ".json")
    r = cli("calibrate", "--quantum", "aer-noisy", "--job", "readout", "--out", str(rec))
    _clean_error_after_progress(r, "ENAMETOOLONG", str(rec))


def _clean_error_after_progress(r, *needles: str) -> None:
    """Exit 2 and one error line (after the progress lines a long command prints first)."""
    code = r.code if hasattr(r, "code") else r.returncode
    assert code == 2 and "Traceback" not in r.stderr, (code, r.stderr)
    errors = [ln for ln in r.stderr.splitlines() if ln.startswith("qnm-hw:")]
    assert len(errors) == 1, r.stderr
    for needle in needles:
        assert needle in errors[0], (needle, errors[0])


def _as_nobody(*args: str, home: Path) -> subprocess.CompletedProcess:
    from tests.conftest import QNM_HW, ROOT

    return subprocess.run(
        ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups", str(QNM_HW), *args],
        capture_output=True, text=True, cwd=ROOT, timeout=600,
        env={**os.environ, "HOME": str(home), "MPLCONFIGDIR": str(home)},
    )  # fmt: skip


def test_permission_denied_is_the_users_environment(tmp_path):
    _hostile("OS errors")
    if os.geteuid() != 0:
        pytest.skip("needs root to run the CLI as another user (setpriv)")
    if shutil.which("setpriv") is None:
        pytest.skip("setpriv is not installed")
    base = Path(tempfile.mkdtemp(dir="/tmp", prefix="qnm-hw-eacces-"))  # outside 0700 parents
    try:
        os.chmod(base, 0o755)
        home = base / "home"
        home.mkdir(mode=0o777)
        os.chmod(home, 0o777)
        cfg = write_tiny(base / "tiny.toml", episodes=1)
        os.chmod(cfg, 0o644)
        locked = base / "locked"  # root's, 0755: user nobody cannot write in it
        locked.mkdir(mode=0o755)
        p = _as_nobody("train", "--config", str(cfg), "--out", str(locked / "run"), home=home)
        if p.returncode == 1 and "PermissionError" in p.stderr:
            pytest.skip(f"the venv is not usable by user nobody here: {p.stderr[-200:]}")
        _clean_error_after_progress(p, "Permission denied", "EACCES", str(locked))
        os.chmod(cfg, 0o600)  # and reading: a config nobody may not read
        p = _as_nobody("show-config", "--config", str(cfg), home=home)
        assert p.returncode == 2 and str(cfg) in p.stderr, p.stderr
        assert "not readable" in p.stderr or "Permission denied" in p.stderr
    finally:
        shutil.rmtree(base, ignore_errors=True)


@pytest.fixture
def small_tmpfs(tmp_path):
    """A 12 MiB tmpfs mounted at tmp_path/mnt (root only; skipped with the reason otherwise)."""
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    r = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=12m", "tmpfs", str(mnt)], capture_output=True
    )
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.decode().strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def _fill(folder: Path, leave: int = 0) -> None:
    """Fill the file system of ``folder`` to the last byte, then free ``leave`` bytes."""
    with open(folder / "filler", "wb") as fh:
        try:
            while True:
                fh.write(b"\0" * (1 << 16))
                fh.flush()
        except OSError:
            pass
    try:
        with open(folder / "filler2", "wb") as fh:  # the last partial block
            while True:
                fh.write(b"\0" * 512)
                fh.flush()
    except OSError:
        pass
    if leave:
        filler = folder / "filler"
        os.truncate(filler, max(0, filler.stat().st_size - leave))


def test_disk_full_during_training_keeps_the_last_checkpoint(cli, finished_run, small_tmpfs):
    _hostile("OS errors")
    run = small_tmpfs / "run"
    shutil.copytree(finished_run, run)
    (run / "config.toml").write_text(
        (run / "config.toml").read_text().replace("episodes = 2", "episodes = 4")
    )
    # Room for the config and an episode's metrics, not for a checkpoint (~120 KB).
    _fill(small_tmpfs, leave=48 << 10)
    r = cli("resume", "--run", str(run))
    _clean_error_after_progress(r, "No space left on device", "ENOSPC", str(run / "checkpoints"))
    RunDirectory(run).verify_checkpoint("ep-000002")  # the previous checkpoint is intact
    assert RunDirectory(run).load_latest()[0] == "ep-000002"
    assert not list((run / "checkpoints").glob("*.tmp*"))  # the failed one is cleared
    # Free the space: the same run resumes from it.
    (small_tmpfs / "filler").unlink()
    assert cli("resume", "--run", str(run), "--no-report").code == 0


def test_disk_full_during_export_and_calibrate(cli, finished_run, small_tmpfs, tmp_path):
    _hostile("OS errors")
    rec = small_tmpfs / "rec.json"
    args = ("calibrate", "--quantum", "aer-noisy", "--job", "readout", "--out", str(rec))
    assert cli(*args).code == 0
    before = rec.read_bytes()
    _fill(small_tmpfs)
    _clean_error_after_progress(cli(*args, "--force"), "ENOSPC", str(rec))
    assert rec.read_bytes() == before  # the previous record is intact
    r = cli("export", "--run", str(finished_run), "--out", str(small_tmpfs / "bundle"))
    assert_clean_user_error(r, "ENOSPC")
    assert not (small_tmpfs / "bundle").exists()
    assert not [p for p in small_tmpfs.iterdir() if p.name.startswith(".bundle.")]


def test_read_only_file_system(cli, finished_run, small_tmpfs, tmp_path):
    _hostile("OS errors")
    cfg = write_tiny(tmp_path / "tiny.toml", episodes=1)
    r = subprocess.run(["mount", "-o", "remount,ro", str(small_tmpfs)], capture_output=True)
    if r.returncode != 0:
        pytest.skip(f"cannot remount read-only: {r.stderr.decode().strip()}")
    r = cli("train", "--config", str(cfg), "--out", str(small_tmpfs / "run"))
    _clean_error_after_progress(r, "Read-only file system", "EROFS", str(small_tmpfs))
    r = cli("export", "--run", str(finished_run), "--out", str(small_tmpfs / "b"))
    assert_clean_user_error(r, "EROFS")


# ------------------------------------------------------------------------------- the umask
def test_written_files_follow_the_umask(tmp_path):
    old = os.umask(0o027)
    try:
        p = write_json_atomic(tmp_path / "sub" / "x.json", {"a": 1})
    finally:
        os.umask(old)
    assert p.stat().st_mode & 0o777 == 0o640
    old = os.umask(0o002)
    try:
        p = write_json_atomic(tmp_path / "y.json", {"a": 1})
    finally:
        os.umask(old)
    assert p.stat().st_mode & 0o777 == 0o664


def test_run_and_bundle_files_are_readable_under_umask_022(finished_run, tmp_path):
    from qnm_hw.evaluation.bundle import export_bundle

    old = os.umask(0o022)
    try:
        bundle = export_bundle(finished_run, tmp_path / "bundle")
    finally:
        os.umask(old)
    for path in [*bundle.iterdir(), *Path(finished_run).rglob("*")]:
        mode = path.stat().st_mode & 0o777
        assert mode == (0o755 if path.is_dir() else 0o644), (path, oct(mode))
