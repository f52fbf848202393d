"""Hostile inputs, by class (issue 39): each class has its rule, one place that enforces it, and
a test here with several inputs of the class (each input counted in the suite's summary).

1. Parsers: every JSON and TOML document is read with bounded nesting
   (:mod:`qnm_hw.core.parsing`); a bundle's QPY header is read by us before qiskit's reader
   (:mod:`qnm_hw.evaluation.qpy_header`; its cases are in tests/evaluation/port/test_bundle.py).
2. Paths: a write never replaces or writes through anything but a regular file
   (:func:`qnm_hw.core.atomic.refuse_special`, in ``write_atomic``); an IBM job journal must be
   a journal of ours, read bounded (:func:`qnm_hw.hardware.quantum.ibm_runtime.read_journal`);
   a name that becomes a path component is one name (:func:`qnm_hw.core.atomic.check_name`).
3. Removal: a run (and a sweep, a port) removes only what it wrote: checkpoint tags matched
   exactly and ``lstat``-checked (:meth:`qnm_hw.runs.directory.RunDirectory.checkpoint_tags`),
   a ``checkpoints`` symlink refused (``_checkpoint_folder``), stale temporaries matched to the
   exact pattern written (:func:`qnm_hw.core.atomic.stale_temporaries`).
4. Bounds: every hash is bounded in bytes before it starts (:func:`qnm_hw.core.atomic.
   sha256_file`: a size over the bound is refused by ``fstat``, never read), a checkpoint's
   files by their manifest sizes (``RunDirectory._limits``).
5. Locks and logs: every writer of a folder holds its lock (:func:`qnm_hw.runs.directory.
   folder_lock`: runs, reports, comparisons; ``RunDirectory.reading`` for export), and an
   append-only log is parsed and rewritten whole, its torn last line dropped, never glued
   (:func:`qnm_hw.core.parsing.loads_json_lines`).
7. Backends: a backend that cannot start is a ConfigError at set-up (exit 2, nothing left
   behind), e.g. :func:`qnm_hw.hardware.quantum.ibm_runtime._fake_device`; a run that failed
   over on most decisions says so at its end (:func:`qnm_hw.cli.commands.runs.failover_warning`).
6. Numbers: every numeric setting at every depth is finite and bounded; ``show-config`` and
   ``train`` refuse the same things; a run that fails at set-up leaves nothing behind.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import socket
import time
import tomllib
import typing
from pathlib import Path

import annotated_types as at
import numpy as np
import pytest
import tomli_w
import torch

from qnm_hw.algorithms.registry import algorithm_names, load_algorithm
from qnm_hw.calibration.registry import load_job
from qnm_hw.cli.commands.runs import failover_warning
from qnm_hw.core import config as C
from qnm_hw.core.atomic import check_name, sha256_file, write_bytes_atomic, write_json_atomic
from qnm_hw.core.checkpoint import Checkpoint
from qnm_hw.core.config import dotted_overrides, load_config, read_config_file
from qnm_hw.core.errors import ConfigError, FileFormatError, UserError
from qnm_hw.core.parsing import MAX_DEPTH, depth
from qnm_hw.core.registry import parse_profile
from qnm_hw.env.config import _INT_BOUNDS, ForestConfig
from qnm_hw.evaluation.bundle import read_manifest
from qnm_hw.evaluation.compare.runner import ResultsLog, run_comparison
from qnm_hw.hardware.quantum.devices import load_calibration_device
from qnm_hw.hardware.quantum.ibm_runtime import _fake_device, read_journal
from qnm_hw.hardware.records import read_record
from qnm_hw.hybrid import config as H
from qnm_hw.runs import driver
from qnm_hw.runs.directory import RunDirectory, RunLocked, folder_lock
from tests.conftest import assert_clean_user_error
from tests.fuzz_mutations import FUZZ_CASES
from tests.runs.conftest import write_tiny


def _case(kind: str) -> None:
    FUZZ_CASES[f"issue-39 class {kind}"] += 1


# --------------------------------------------------------------------- 1. parsers
def _deep(n: int, toml: bool) -> str:
    return ("a = " if toml else "") + "[" * n + "]" * n


def _bundle(tmp_path, text):
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "manifest.json").write_text(text)
    return read_manifest(tmp_path / "b")


def _checkpoint(tmp_path, text):
    folder = tmp_path / "run" / "checkpoints" / "ep-000001"
    folder.mkdir(parents=True)
    (folder / "MANIFEST.json").write_text(text)
    return RunDirectory(tmp_path / "run").verify_checkpoint("ep-000001")


def _file(reader, name):
    def read(tmp_path, text):
        (tmp_path / name).write_text(text)
        return reader(tmp_path / name if reader is not load_job else str(tmp_path / name))

    return read


_JSON_READERS = {
    "bundle manifest": _bundle,
    "checkpoint manifest": _checkpoint,
    "calibration record": _file(read_record, "rec.json"),
    "device record": _file(load_calibration_device, "dev.json"),
}
_TOML_READERS = {
    "run config": _file(read_config_file, "cfg.toml"),
    "backend profile": lambda tmp_path, text: parse_profile(text, "p.toml"),
    "calibration job": _file(load_job, "job.toml"),
}


@pytest.mark.parametrize("levels", [100_000, 2_000, MAX_DEPTH + 1])
@pytest.mark.parametrize("reader", sorted(_JSON_READERS) + sorted(_TOML_READERS))
def test_every_json_and_toml_reader_bounds_nesting(tmp_path, reader, levels):
    _case("1: nesting bombs")
    toml = reader in _TOML_READERS
    read = (_TOML_READERS if toml else _JSON_READERS)[reader]
    with pytest.raises(UserError, match="nest") as err:
        read(tmp_path, _deep(levels, toml))
    assert "\n" not in str(err.value)


@pytest.mark.parametrize(
    "pair",
    [
        "env.options.x=" + "[" * 5000 + "]" * 5000,
        ".".join(["a"] * 5000) + "=1",
        "a.b=" + "[" * 70 + "]" * 70,
    ],
)
def test_a_set_flag_is_bounded_too(pair):
    _case("1: nesting bombs")
    with pytest.raises(ConfigError, match="nested too deeply"):
        dotted_overrides([pair])


def test_the_depth_walk_is_bounded_and_iterative():
    doc: list = []
    for _ in range(100_000):
        doc = [doc]
    assert depth(doc) == MAX_DEPTH + 1  # stops counting past the limit, no RecursionError
    assert depth({"a": [1, {"b": 2}]}) == 3 and depth(5) == 0


# --------------------------------------------------------------------- 2. paths
def _special_target(tmp_path, kind):
    path = tmp_path / "target"
    if kind == "symlink":
        (tmp_path / "victim").write_text("keep me")
        os.symlink(tmp_path / "victim", path)
    elif kind == "dangling symlink":
        os.symlink(tmp_path / "nowhere", path)
    elif kind == "fifo":
        os.mkfifo(path)
    elif kind == "folder":
        path.mkdir()
    elif kind == "char device":
        os.symlink("/dev/null", tmp_path / "dev")
        return Path("/dev/null")
    elif kind == "socket":
        with socket.socket(socket.AF_UNIX) as sock:
            sock.bind(str(path))  # the socket file stays after the close
    return path


_SPECIAL = ["symlink", "dangling symlink", "fifo", "folder", "char device", "socket"]


@pytest.mark.parametrize("kind", _SPECIAL)
@pytest.mark.parametrize("writer", ["bytes", "json"])
def test_a_write_never_replaces_or_follows_a_special_file(tmp_path, kind, writer):
    _case("2: writes onto special files")
    path = _special_target(tmp_path, kind)
    before = os.lstat(path)
    with pytest.raises(UserError, match="not a regular file; refused") as err:
        if writer == "bytes":
            write_bytes_atomic(path, b"x")
        else:
            write_json_atomic(path, {"a": 1})
    assert "\n" not in str(err.value)
    after = os.lstat(path)
    assert (after.st_mode, after.st_ino) == (before.st_mode, before.st_ino)
    if kind == "symlink":
        assert (tmp_path / "victim").read_text() == "keep me"
    assert not (tmp_path / "nowhere").exists()


def _journal_profile(tmp_path, journal):
    path = tmp_path / "ibm-journal.toml"
    path.write_text(
        'name = "ibm-journal"\nkind = "quantum"\nimplementation = "ibm-runtime"\n[options]\n'
        f'local_fake_backend = "FakeNairobiV2"\nmode = "job"\nshots = 100\njournal = "{journal}"\n'
    )
    return path


@pytest.mark.parametrize("kind", ["fifo", "char device", "symlink", "a user's file"])
def test_calibrate_refuses_a_journal_that_is_not_a_journal_at_set_up(cli, tmp_path, kind):
    _case("2: IBM job journals")
    if kind == "a user's file":
        journal = tmp_path / "notes.txt"
        journal.write_text("my notes\n")
    else:
        journal = _special_target(tmp_path, kind)
    before = os.lstat(journal)
    out = tmp_path / "rec.json"
    r = cli("calibrate", "--quantum", str(_journal_profile(tmp_path, journal)), "--out", str(out))
    assert_clean_user_error(r, "journal")
    assert (os.lstat(journal).st_mode, os.lstat(journal).st_ino) == (before.st_mode, before.st_ino)
    assert not out.exists()
    if kind == "a user's file":
        assert journal.read_text() == "my notes\n"
    if kind == "symlink":
        assert (tmp_path / "victim").read_text() == "keep me"


@pytest.mark.parametrize(
    ("content", "needle"),
    [
        (b"[1, 2]\n", "not a job journal"),
        (b'{"job_id": 5}\n', "not a job journal"),
        (b'not json\n{"job_id": "b"}\n', "not valid JSON"),
        (b"[" * 100_000 + b"\n", "nests too deeply"),
        (b"\xff\xfe\n", "journal"),
        (None, "limit"),  # a sparse file past the bound: never read whole
    ],
)
def test_a_journal_is_read_bounded_and_must_hold_job_entries(tmp_path, content, needle):
    _case("2: IBM job journals")
    path = tmp_path / "journal.jsonl"
    if content is None:
        with open(path, "wb") as fh:
            fh.truncate(1 << 40)
    else:
        path.write_bytes(content)
    with pytest.raises(ConfigError, match=needle):
        read_journal(path)


_BAD_NAMES = ["../../../escaped-port", "a/b", "..", ".hidden", "", "x" * 200, "nul\x00", "a\\b"]


@pytest.mark.parametrize("name", _BAD_NAMES)
def test_a_name_that_becomes_a_path_is_one_name(tmp_path, name):
    _case("2: names as paths")
    text = tomli_w.dumps({"name": name, "kind": "quantum", "implementation": "aer"})
    with pytest.raises(ConfigError, match="cannot name a file or folder|non-empty") as err:
        parse_profile(text, "p.toml")
    assert "\n" not in str(err.value)
    with pytest.raises(UserError, match="cannot name"):
        check_name(name, "bundle name")


def test_a_profile_named_as_a_path_is_refused_by_the_cli_and_writes_nothing(cli, tmp_path):
    _case("2: names as paths")
    work = tmp_path / "a" / "b" / "c"
    work.mkdir(parents=True)
    profile = work / "escape.toml"
    profile.write_text('name = "../../../escaped-port"\nkind = "quantum"\nimplementation = "aer"\n')
    r = cli("calibrate", "--quantum", str(profile), "--job", "readout", "--out", "r.json", cwd=work)
    assert_clean_user_error(r, "cannot name a file or folder")
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["a", "b", "c", "escape.toml"]
    for good in ["aer-noisy", "ibm_fake.v2+x", "my policy"]:
        assert check_name(good, "name") == good


# --------------------------------------------------------------------- 3. removal
def _ckpt() -> Checkpoint:
    return Checkpoint(tensors={"w": torch.zeros(2)}, arrays={"a": np.zeros(2)}, state={"k": 1})


#: What a user may keep in RUN/checkpoints/: none of it is a checkpoint of the run.
_NOT_CHECKPOINTS = ["aaa-notes", "ep-1", "ep-000001-mine", "ep-000001.tmp-mine", "backup.tmp"]


def _plant(folder, outside):
    for name in _NOT_CHECKPOINTS:
        (folder / name).mkdir(parents=True)
        (folder / name / "keep.txt").write_text("mine")
    (outside / "ep-000000").mkdir(parents=True)
    (outside / "ep-000000" / "keep.txt").write_text("mine")
    os.symlink(outside / "ep-000000", folder / "ep-000000")  # sorts first, links elsewhere
    (folder / "ep-000009").write_text("a file named like a tag")


def _untouched(folder, outside):
    for name in _NOT_CHECKPOINTS:
        assert (folder / name / "keep.txt").read_text() == "mine", name
    assert (outside / "ep-000000" / "keep.txt").read_text() == "mine"
    assert (folder / "ep-000009").is_file()


@pytest.mark.parametrize("action", ["prune", "rewind", "restart", "replace", "lock"])
def test_a_run_removes_only_checkpoints_it_wrote(tmp_path, action):
    _case("3: folders a run did not write")
    rd, outside = RunDirectory(tmp_path / "run"), tmp_path / "elsewhere"
    _plant(rd.ckpt_dir, outside)
    with rd.locked():
        for ep in range(1, 5):
            rd.save_checkpoint(f"ep-{ep:06d}", _ckpt(), keep=2)
        assert rd.checkpoint_tags() == ["ep-000003", "ep-000004"]
        if action == "rewind":
            rd.rewind_to("ep-000003")
            assert rd.checkpoint_tags() == ["ep-000003"]
        elif action == "restart":
            rd.discard_checkpoints()
            assert rd.checkpoint_tags() == []
        elif action == "replace":
            rd.clear_run()
    with rd.locked():  # a new writer clears stale temporaries: exactly those
        pass
    _untouched(rd.ckpt_dir, outside)


@pytest.mark.parametrize("command", ["train", "resume"])
def test_a_checkpoints_symlink_is_refused_never_followed(cli, tmp_path, command):
    _case("3: checkpoints symlink")
    out, target = tmp_path / "run", tmp_path / "target"
    (target / "aaa").mkdir(parents=True)
    (target / "ep-000001").mkdir()
    out.mkdir()
    os.symlink(target, out / "checkpoints")
    cfg = write_tiny(tmp_path / "tiny.toml", episodes=1)
    args = ["--config", str(cfg), "--out", str(out)] if command == "train" else ["--run", str(out)]
    if command == "resume":
        (out / "config.toml").write_text(cfg.read_text())
    assert_clean_user_error(cli(command, *args), "symbolic link")
    assert sorted(p.name for p in target.iterdir()) == ["aaa", "ep-000001"]
    assert not list((target / "ep-000001").iterdir())


def test_clean_ups_remove_only_the_temporaries_of_the_pattern_written(tmp_path):
    _case("3: temporaries")
    keep = [".x.json.mine.tmp", ".x.json.abcdefgh.tmp.bak", ".x.json.toolongname.tmp"]
    for name in keep:
        (tmp_path / name).write_text("mine")
    (tmp_path / "target").mkdir()
    os.symlink(tmp_path / "target", tmp_path / ".x.json.abcdefgh.tmp")  # a link, not ours
    (tmp_path / ".x.json.stale123.tmp").write_text("a killed writer's")
    write_json_atomic(tmp_path / "x.json", {"a": 1})
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        [*keep, "target", ".x.json.abcdefgh.tmp", "x.json"]
    )


# --------------------------------------------------------------------- 4. bounds
@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    folder = tmp_path_factory.mktemp("bounded-run")
    cfg = load_config(
        config_file=write_tiny(folder / "tiny.toml", episodes=2),
        overrides={"out": str(folder / "run")},
    )
    return driver.train(cfg)


def _sparse(path, size=1 << 40):
    path.unlink()
    with open(path, "wb") as fh:
        fh.truncate(size)  # 1 TiB that takes no disk: hashing it whole would take hours


@pytest.mark.parametrize(
    "case",
    ["newest tensors", "newest arrays", "newest state", "every tensors", "old manifest", "fifo"],
)
def test_resume_never_hashes_or_reads_a_file_past_its_bound(cli, finished, tmp_path, case):
    _case("4: bounded hashes")
    run = tmp_path / "run"
    shutil.copytree(finished, run)
    (run / ".lock").unlink(missing_ok=True)
    tags = RunDirectory(run).checkpoint_tags()
    hit = tags if case == "every tensors" else tags[-1:]
    name = {"newest arrays": "arrays.npz", "newest state": "state.json"}.get(
        case, "tensors.safetensors"
    )
    for tag in hit:
        path = run / "checkpoints" / tag / name
        if case == "fifo":
            path.unlink()
            os.mkfifo(path)
        else:
            _sparse(path)
        if case == "old manifest":  # written before checkpoints recorded sizes
            m = json.loads((path.parent / "MANIFEST.json").read_text())
            del m["bytes"]
            (path.parent / "MANIFEST.json").write_text(json.dumps(m))
    start = time.monotonic()
    r = cli("resume", "--run", str(run), "--no-report", timeout=300)
    assert time.monotonic() - start < 120, "a bounded check takes seconds"
    if case == "every tensors":
        assert_clean_user_error(r, "none of its 2 checkpoints verifies")
    else:  # the newest is skipped for the previous one, which verifies
        assert r.code == 0, r.stderr


@pytest.mark.parametrize("kind", ["sparse", "symlink", "fifo", "folder"])
def test_sha256_file_is_bounded_and_regular_only(tmp_path, kind):
    _case("4: bounded hashes")
    path = tmp_path / "f"
    if kind == "sparse":
        path.write_bytes(b"")
        _sparse(path)
    else:
        path = _special_target(tmp_path, kind)
    with pytest.raises(FileFormatError, match="limit|symbolic link|not a regular|FIFO|folder"):
        sha256_file(path, 1 << 20, "checkpoint file")


# --------------------------------------------------------------------- 5. locks and logs
def _snapshot(folder):
    return {p: p.stat().st_mtime_ns for p in folder.rglob("*") if p.name != ".lock"}


@pytest.mark.parametrize("command", ["report", "export", "evaluate", "resume"])
def test_no_writer_touches_a_run_another_process_holds(cli, finished, tmp_path, command):
    _case("5: writers under another's lock")
    run = tmp_path / "run"
    shutil.copytree(finished, run)
    (run / ".lock").unlink(missing_ok=True)
    before = _snapshot(run)
    args = {"export": ["--out", str(tmp_path / "bundle")]}.get(command, [])
    with RunDirectory(run).locked():
        r = cli(command, "--run", str(run), *args)
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("qnm-hw:")]
    assert r.code == 2 and len(lines) == 1 and "in use by another qnm-hw process" in lines[0]
    assert _snapshot(run) == before
    assert not (tmp_path / "bundle").exists()


def test_a_comparison_refuses_a_folder_another_comparison_holds(tmp_path):
    _case("5: writers under another's lock")
    calls = []
    with folder_lock(tmp_path / "cmp", "comparison folder"):
        with pytest.raises(RunLocked, match="comparison folder"):
            run_comparison(
                ["random"],
                1,
                tmp_path / "cmp",
                episodes=1,
                executor="sequential",
                task_fn=lambda task: calls.append(task) or {},
            )
    assert calls == []


_RECORD = b'{"algo": "random", "seed": 0, "status": "trained"}\n'


@pytest.mark.parametrize(
    ("log", "kept"),
    [
        (_RECORD + b'{"algo": "vdn", "se', 1),  # torn last line: dropped, never glued
        (_RECORD * 2 + b"\x00\x00\x00", 2),  # a tail of NULs (a disk that lost the tail)
        (_RECORD + b'{"algo": "vdn"}', 2),  # complete but no final newline: kept
        (b"", 0),
    ],
)
def test_an_append_after_a_torn_line_repairs_the_log(tmp_path, log, kept):
    _case("5: torn logs")
    path = tmp_path / "results.jsonl"
    path.write_bytes(log)
    ResultsLog(path).append({"algo": "qmix", "seed": 1})
    lines = path.read_bytes().split(b"\n")
    assert lines[-1] == b"" and all(json.loads(ln) for ln in lines[:-1])
    assert len(lines) - 1 == kept + 1 and json.loads(lines[-2])["algo"] == "qmix"


@pytest.mark.parametrize("log", [b"garbage\n" + _RECORD, _RECORD + b"[1, 2]\n", None])
def test_a_log_that_is_not_ours_is_refused_never_appended_to(tmp_path, log):
    _case("5: torn logs")
    path = tmp_path / "results.jsonl"
    if log is None:
        os.mkfifo(path)
    else:
        path.write_bytes(log)
    with pytest.raises(UserError):
        ResultsLog(path).append({"algo": "qmix"})
    if log is not None:
        assert path.read_bytes() == log


# --------------------------------------------------------------------- 6. numbers
NAN, INF = math.nan, math.inf
#: (override table, the dotted key the one-line error must name)
_NON_FINITE = [
    ({"algorithms": {"vdn": {"lr": NAN}}}, "algorithms.vdn.lr"),
    ({"algorithms": {"mappo": {"clip": INF}}}, "algorithms.mappo.clip"),
    ({"algorithms": {"qmix": {"hidden": [64, -INF]}}}, "algorithms.qmix.hidden.1"),
    ({"env": {"options": {"tree_density": NAN}}}, "env.options.tree_density"),
    ({"env": {"options": {"reward_weights": {"collision": -INF}}}}, "reward_weights.collision"),
    ({"env": {"options": {"energy_capacity": NAN}}}, "env.options.energy_capacity"),
    ({"train": {"gamma": NAN}}, "train.gamma"),
    ({"safety": {"timeout_s": INF}}, "safety.timeout_s"),
]


@pytest.mark.parametrize(("table", "key"), _NON_FINITE)
def test_a_non_finite_number_at_any_depth_is_one_line_naming_its_key(table, key):
    _case("6: non-finite settings")
    with pytest.raises(ConfigError, match="finite number") as err:
        load_config("demo", overrides=table)
    assert key in str(err.value) and "\n" not in str(err.value)


_OUT_OF_BOUNDS = [
    ({"env": {"options": {"n_hot_spots": 1_000_000_000}}}, "n_hot_spots"),
    ({"env": {"options": {"n_dynamic_obstacles": 10**7}}}, "n_dynamic_obstacles"),
    ({"env": {"options": {"v_max": 10**9}}}, "v_max"),
    ({"env": {"options": {"energy_capacity": 1e300}}}, "energy_capacity"),
    ({"env": {"options": {"reward_weights": {"coverage": 1e40}}}}, "reward_weights.coverage"),
    ({"env": {"options": {"world_seed": 2**63}}}, "world_seed"),
    ({"env": {"options": {"n_dynamic_obstacles": 9000}}, "env_size": [12, 12, 5]}, "do not fit"),
    ({"algorithms": {"vdn": {"lr": 1e6}}}, "algorithms.vdn"),
    ({"algorithms": {"mappo": {"grad_clip": 1e300}}}, "algorithms.mappo"),
]


@pytest.mark.parametrize(("table", "needle"), _OUT_OF_BOUNDS)
def test_an_unbounded_number_in_a_free_table_is_refused_before_a_run(table, needle):
    _case("6: unbounded settings")
    table = dict(table)
    if "env_size" in table:
        table["env"] = {**table["env"], "size": table.pop("env_size")}
    cfg = load_config("demo", overrides=table)  # the free tables are checked by their owner
    with pytest.raises(ConfigError, match=needle) as err:
        driver.check_settings(cfg)
    assert "\n" not in str(err.value)


def _unbounded_fields(model: typing.Any) -> list[str]:
    out = []
    for name, f in model.model_fields.items():
        if f.annotation in (int, float):
            low = any(isinstance(m, at.Ge | at.Gt) for m in f.metadata)
            high = any(isinstance(m, at.Le | at.Lt) for m in f.metadata)
            if not (low and high):
                out.append(f"{model.__name__}.{name}")
    return out


def test_every_numeric_setting_has_both_bounds():
    models = [C.EnvConfig, H.QuantumConfig, H.NeuroConfig, C.TrainConfig, H.SafetyConfig]
    models += [C.RunConfig] + [load_algorithm(n).Config for n in algorithm_names()]
    assert [f for m in models for f in _unbounded_fields(m)] == []
    ints = {f.name for f in ForestConfig.__dataclass_fields__.values() if f.type == "int"}
    assert ints - {"sensor_radius"} <= set(_INT_BOUNDS)


_CLI_CASES = {
    "vdn-nan": {"algorithms": {"vdn": {"lr": NAN}}},
    "tree-nan": {"env": {"options": {"tree_density": NAN}}},
    "hot-spots": {"env": {"options": {"n_hot_spots": 1_000_000_000}}},
    "reward-inf": {"env": {"options": {"reward_weights": {"energy": INF}}}},
    "vdn-huge": {"algorithms": {"vdn": {"lr": 1e300}}},
}


@pytest.mark.parametrize("name", sorted(_CLI_CASES))
def test_show_config_and_train_refuse_the_same_things_and_train_leaves_nothing(cli, tmp_path, name):
    _case("6: show-config and train agree")
    tiny = tomllib.loads(write_tiny(tmp_path / "tiny.toml", episodes=1).read_text())
    cfg = tmp_path / "hostile.toml"
    cfg.write_text(tomli_w.dumps(C._merge(tiny, _CLI_CASES[name])))
    shown = cli("show-config", "--config", str(cfg))
    assert_clean_user_error(shown)
    trained = cli("train", "--config", str(cfg), "--out", str(tmp_path / "run"))
    assert_clean_user_error(trained)
    assert trained.stderr == shown.stderr
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("name", ["hot-spots", "vdn-huge"])
def test_compare_refuses_them_before_any_run(cli, tmp_path, name):
    _case("6: show-config and train agree")
    cfg = tmp_path / "hostile.toml"
    cfg.write_text(tomli_w.dumps(_CLI_CASES[name]))
    out = tmp_path / "cmp"
    r = cli("compare", "--config", str(cfg), "--algos", "random", "--seeds", "1", "--out", str(out))
    assert_clean_user_error(r)
    assert not out.exists()


@pytest.mark.parametrize("where", ["make_env", "make_algorithm", "save_config"])
@pytest.mark.parametrize("folder_existed", [False, True])
def test_a_run_that_fails_at_set_up_leaves_nothing_behind(
    tmp_path, monkeypatch, where, folder_existed
):
    _case("6: failed set-up")
    out = tmp_path / "run"
    if folder_existed:
        out.mkdir()
        (out / "notes.txt").write_text("mine")
    cfg = load_config(
        config_file=write_tiny(tmp_path / "tiny.toml", episodes=1), overrides={"out": str(out)}
    )

    def broken(*args, **kwargs):
        raise ConfigError(f"{where} cannot start")

    monkeypatch.setattr(driver, where, broken)
    with pytest.raises(ConfigError, match="cannot start"):
        driver.train(cfg)
    if folder_existed:
        assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]
    else:
        assert not out.exists()


# --------------------------------------------------------------------- 7. backends
_NOT_DEVICES = ["FakeProviderForBackendV2", "FakeBackendV2", "FakeNope", "os.system", ""]


@pytest.mark.parametrize("name", _NOT_DEVICES)
def test_a_fake_backend_that_is_not_a_device_is_refused_when_built(name):
    _case("7: backends that cannot start")
    pytest.importorskip("qiskit_ibm_runtime")
    with pytest.raises(ConfigError, match="local_fake_backend") as err:
        _fake_device(name)
    assert "\n" not in str(err.value)


def test_a_fake_device_is_built():
    pytest.importorskip("qiskit_ibm_runtime")
    assert _fake_device("FakeNairobiV2").num_qubits == 7


def _fake_profile(tmp_path, name):
    path = tmp_path / "ibm-x.toml"
    path.write_text(
        'name = "ibm-x"\nkind = "quantum"\nimplementation = "ibm-runtime"\n[options]\n'
        f'local_fake_backend = "{name}"\nmode = "job"\nshots = 100\n'
    )
    return path


@pytest.mark.parametrize("name", ["FakeProviderForBackendV2", "FakeNope"])
@pytest.mark.parametrize("command", ["train", "calibrate"])
def test_train_and_calibrate_refuse_a_backend_that_cannot_start(cli, tmp_path, name, command):
    _case("7: backends that cannot start")
    pytest.importorskip("qiskit_ibm_runtime")
    profile = str(_fake_profile(tmp_path, name))
    out = tmp_path / "out"
    if command == "train":
        tiny = tomllib.loads(write_tiny(tmp_path / "tiny.toml", episodes=1).read_text())
        cfg = tmp_path / "no-mitigation.toml"
        cfg.write_text(tomli_w.dumps(C._merge(tiny, {"quantum": {"mitigation": []}})))
        r = cli("train", "--config", str(cfg), "--quantum", profile, "--out", str(out))
    else:
        r = cli("calibrate", "--quantum", profile, "--job", "readout", "--out", str(out))
    # One error line (train prints its run folder first), exit 2, nothing left behind.
    errors = [ln for ln in r.stderr.splitlines() if ln.startswith("qnm-hw:")]
    assert r.code == 2 and len(errors) == 1 and "Traceback" not in r.stderr, r.stderr
    assert f"local_fake_backend {name!r}" in errors[0]
    assert not out.exists()


@pytest.mark.parametrize(("failovers", "warned"), [(0.0, False), (16.0, False), (36.0, True)])
def test_a_run_that_failed_over_on_most_decisions_says_so(finished, failovers, warned):
    _case("7: failover warnings")
    # the tiny run: 2 agents x 20 steps = 40 decisions per episode
    final = {"failovers": failovers, "quantum_failures": 8.0, "quantum_failovers": failovers}
    line = failover_warning(finished, final)
    assert (line is not None) == warned
    if warned:
        assert "90% of the final evaluation's decisions failed over" in line
        assert "quantum 8 failures" in line and "\n" not in line


def test_a_backend_failing_every_call_trains_to_the_end_and_says_so(cli, tmp_path):
    _case("7: failover warnings")
    dead = tmp_path / "dead-q.toml"
    dead.write_text(
        'name = "dead-q"\nkind = "quantum"\nimplementation = "faulty-quantum"\n[options]\n'
        'inner = "aer-statevector"\nfail_rate = 1.0\nfault_seed = 3\n'
    )
    cfg = write_tiny(tmp_path / "tiny.toml", episodes=1)
    cfg.write_text(cfg.read_text() + "[safety]\nretries = 0\n")
    r = cli("train", "--config", str(cfg), "--quantum", str(dead), "--out", str(tmp_path / "r"))
    assert r.code == 0, r.stderr  # failover is for faults during a run
    assert "failed over to the prior" in r.stdout
