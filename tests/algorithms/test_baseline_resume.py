"""Checkpoint/restore is exact: a run killed after episode 3 and resumed ends identical."""

from __future__ import annotations

import csv
import shutil

import numpy as np
import pytest
import torch

from qnm_hw.algorithms.registry import load_algorithm
from qnm_hw.core.errors import FileFormatError
from qnm_hw.runs.directory import RunDirectory
from qnm_hw.runs.driver import env_spec, make_env, resume, train

BASELINES = ["vdn", "qmix", "vdn-snn", "vdn-dqn", "mappo", "maddpg", "qmix-lag", "mappo-lag"]


def _rows(run_dir, name="metrics.csv"):
    with open(run_dir / name, newline="") as fh:
        rows = list(csv.DictReader(fh))
    wall = lambda k: k.endswith("_time_s") or k.endswith("_latency_ms")  # noqa: E731
    return [{k: v for k, v in r.items() if not wall(k)} for r in rows]


@pytest.mark.parametrize("algo", BASELINES)
def test_resumed_run_ends_identical(tiny_config, tmp_path, algo):
    cfg = tiny_config(algo, 4, seed=3, out=str(tmp_path / "whole"))
    cfg.train.eval_every = 2
    whole = train(cfg)
    cut = train(cfg.model_copy(update={"out": str(tmp_path / "cut")}))
    # Simulate a kill during episode 4: its checkpoint never landed.
    shutil.rmtree(cut / "checkpoints" / "ep-000004")
    resume(cut)
    assert _rows(whole) == _rows(cut)
    assert _rows(whole, "eval.csv") == _rows(cut, "eval.csv")
    _, a = RunDirectory(whole).load_latest()
    _, b = RunDirectory(cut).load_latest()
    assert a.tensors.keys() == b.tensors.keys() and len(a.tensors) > 4
    for k in a.tensors:
        assert torch.equal(a.tensors[k], b.tensors[k]), k
    assert a.arrays.keys() == b.arrays.keys()
    for k in a.arrays:
        np.testing.assert_array_equal(a.arrays[k], b.arrays[k])
    strip = lambda s: {k: v for k, v in s.items() if k != "runner"}  # noqa: E731
    assert strip(a.state) == strip(b.state)
    if not algo.startswith("mappo"):  # on-policy: no replay to keep
        assert a.arrays["replay_meta"][1] == 4 * cfg.env.max_cycles


def test_restore_refuses_another_algorithms_checkpoint(tiny_config, tmp_path):
    cfg = tiny_config("vdn", 1, out=str(tmp_path / "vdn"))
    _, ckpt = RunDirectory(train(cfg)).load_latest()
    env = make_env(cfg)
    qmix = load_algorithm("qmix")(cfg.model_copy(update={"algo": "qmix"}), env_spec(env))
    with pytest.raises(FileFormatError, match="written by 'vdn'"):
        qmix.restore(ckpt)
