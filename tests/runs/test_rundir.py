import json
import multiprocessing as mp

import numpy as np
import pytest
import torch

from qnm_hw.core.checkpoint import Checkpoint
from qnm_hw.core.errors import FileFormatError
from qnm_hw.runs.directory import RunDirectory, RunLocked


def _ckpt(v: float) -> Checkpoint:
    return Checkpoint(
        tensors={"w": torch.full((3, 2), v)},
        arrays={"replay": np.arange(6, dtype=np.float32) * v},
        state={"episode": int(v), "rng": np.random.default_rng(1).bit_generator.state},
    )


def test_checkpoint_round_trip_and_latest(tmp_path):
    rd = RunDirectory(tmp_path / "run")
    with rd.locked():
        rd.save_checkpoint("ep-000001", _ckpt(1.0))
        rd.save_checkpoint("ep-000002", _ckpt(2.0))
        tag, ck = rd.load_latest()
    assert tag == "ep-000002"
    assert torch.equal(ck.tensors["w"], torch.full((3, 2), 2.0))
    np.testing.assert_array_equal(ck.arrays["replay"], np.arange(6, dtype=np.float32) * 2)
    assert ck.state["episode"] == 2
    rng = np.random.default_rng(0)
    rng.bit_generator.state = ck.state["rng"]
    assert rng.integers(1 << 30) == np.random.default_rng(1).integers(1 << 30)


def test_keeps_only_the_newest_checkpoints(tmp_path):
    rd = RunDirectory(tmp_path)
    with rd.locked():
        for k in range(1, 5):
            rd.save_checkpoint(f"ep-{k:06d}", _ckpt(k))
    assert rd.checkpoint_tags() == ["ep-000003", "ep-000004"]


@pytest.mark.parametrize(
    "victim", ["tensors.safetensors", "arrays.npz", "state.json", "MANIFEST.json"]
)
def test_corrupt_checkpoint_is_skipped_for_the_previous(tmp_path, victim):
    rd = RunDirectory(tmp_path)
    with rd.locked():
        rd.save_checkpoint("ep-000001", _ckpt(1.0))
        rd.save_checkpoint("ep-000002", _ckpt(2.0))
    path = rd.ckpt_dir / "ep-000002" / victim
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(FileFormatError):
        rd.verify_checkpoint("ep-000002")
    tag, ck = rd.load_latest()
    assert tag == "ep-000001" and ck.state["episode"] == 1


def test_pickle_in_npz_is_refused(tmp_path):
    rd = RunDirectory(tmp_path)
    with rd.locked():
        rd.save_checkpoint("ep-000001", _ckpt(1.0))
    folder = rd.ckpt_dir / "ep-000001"
    with open(folder / "arrays.npz", "wb") as fh:
        np.savez(fh, evil=np.array([{"a": 1}], dtype=object))
    # Even with a matching hash the loader never unpickles.
    manifest = json.loads((folder / "MANIFEST.json").read_text())
    from qnm_hw.core.atomic import sha256_file

    manifest["sha256"]["arrays.npz"] = sha256_file(folder / "arrays.npz")
    (folder / "MANIFEST.json").write_text(json.dumps(manifest))
    with pytest.raises(FileFormatError):
        rd.load_checkpoint("ep-000001")


def test_partial_checkpoint_folder_is_discarded(tmp_path):
    rd = RunDirectory(tmp_path)
    (rd.ckpt_dir / "ep-000009.tmp-123").mkdir(parents=True)
    with rd.locked():
        assert rd.checkpoint_tags() == []
    assert not (rd.ckpt_dir / "ep-000009.tmp-123").exists()


def _hold_lock(path, ready, release):
    with RunDirectory(path).locked():
        ready.set()
        release.wait(10)


def test_second_writer_is_refused(tmp_path):
    ctx = mp.get_context("spawn")
    ready, release = ctx.Event(), ctx.Event()
    proc = ctx.Process(target=_hold_lock, args=(str(tmp_path), ready, release))
    proc.start()
    try:
        assert ready.wait(30)
        with pytest.raises(RunLocked, match="in use by another qnm-hw process"):
            with RunDirectory(tmp_path).locked():
                pass
    finally:
        release.set()
        proc.join(10)
    with RunDirectory(tmp_path).locked():  # free again once the holder is gone
        pass


def test_metrics_csv_is_exact_and_union_of_columns(tmp_path):
    rd = RunDirectory(tmp_path)
    rd.write_metrics([{"episode": 0, "return": 0.1}, {"episode": 1, "return": 1 / 3, "kl": 2.0}])
    lines = (tmp_path / "metrics.csv").read_text().splitlines()
    assert lines[0] == "episode,return,kl"
    assert float(lines[2].split(",")[1]) == 1 / 3
