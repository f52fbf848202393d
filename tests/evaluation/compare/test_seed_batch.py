"""Seed batches (``compare --seed-batch``): each seed's run is bit for bit the solo run's."""

from __future__ import annotations

import csv
import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from qnm_hw.evaluation.compare.runner import (
    RESULTS_FILE,
    plan_tasks,
    seed_batches,
    unbatched_rows,
)
from qnm_hw.evaluation.compare.tasks import SeedBatchTask, run_seed_batch, run_task
from qnm_hw.runs.directory import RunDirectory
from qnm_hw.spiking.learner import SpikingDQN
from tests.conftest import ROOT, assert_clean_user_error, kill_when, run_cli

#: The rows whose learners batch their updates across seeds (the VDN family and the hybrid).
BATCHED = ("vdn-snn", "vdn-dqn", "vdn", "qmix", "hybrid")


def _settings(tiny: dict) -> dict:
    """Tiny forest of 15-step episodes, torch-lif decisions, updates from the first episode."""
    train = {**tiny["train"], "episodes": 3, "batch_size": 8, "checkpoint_every": 1}
    env = {**tiny["env"], "max_cycles": 15}
    return {**tiny, "env": env, "train": train, "neuro": {"backend": "torch-lif"}}


def _plan(algo: str, out: Path, tiny: dict, seeds: int = 3):
    tasks = plan_tasks([algo], seeds, out, preset=None, overrides=_settings(tiny), eval_episodes=0)
    return [t for t in tasks if t.algo == algo]


def _csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    wall = ("_time_s", "_latency_ms")
    return [{k: v for k, v in r.items() if not k.endswith(wall)} for r in rows]


def _runner_state(state: dict) -> dict:
    state = json.loads(json.dumps(state))
    runner = state.get("runner", {})
    for key in ("rows", "eval_rows"):
        runner[key] = [
            {k: v for k, v in r.items() if not k.endswith(("_time_s", "_latency_ms"))}
            for r in runner.get(key, [])
        ]
    return state


def assert_same_run(a: Path, b: Path) -> None:
    """Metrics, evaluations and every checkpoint of two run folders equal (wall clock aside)."""
    for name in ("metrics.csv", "eval.csv"):
        assert _csv(a / name) == _csv(b / name), name
    ra, rb = RunDirectory(a), RunDirectory(b)
    assert ra.checkpoint_tags() == rb.checkpoint_tags()
    assert ra.checkpoint_tags(), "no checkpoint written"
    for tag in ra.checkpoint_tags():
        ca, cb = ra.load_checkpoint(tag), rb.load_checkpoint(tag)
        assert ca.tensors.keys() == cb.tensors.keys()
        for key in ca.tensors:
            assert torch.equal(
                torch.as_tensor(ca.tensors[key]), torch.as_tensor(cb.tensors[key])
            ), (
                tag,
                key,
            )
        assert ca.arrays.keys() == cb.arrays.keys()
        for key in ca.arrays:
            assert (ca.arrays[key] == cb.arrays[key]).all(), (tag, key)
        assert _runner_state(ca.state) == _runner_state(cb.state), tag


@pytest.mark.parametrize("algo", BATCHED)
def test_a_seed_batch_writes_each_seed_as_its_solo_run(tmp_path, tiny, algo, monkeypatch):
    solo = _plan(algo, tmp_path / "solo", tiny)
    batch = _plan(algo, tmp_path / "batch", tiny)
    for task in solo:
        assert run_task(task)["status"] == "trained"
    groups = []  # the hybrid's stacked DQN updates: how many seeds each took together
    real = SpikingDQN.stacked_update
    batched = staticmethod(lambda items: groups.append(len(items)) or real(items))
    monkeypatch.setattr(SpikingDQN, "stacked_update", batched)
    ends = run_seed_batch(SeedBatchTask(tuple(batch)))["runs"]
    assert algo != "hybrid" or max(groups) == 3, groups
    assert [e["result"]["status"] for e in ends] == ["trained"] * 3, ends
    for s, b in zip(solo, batch, strict=True):
        assert_same_run(Path(s.out), Path(b.out))
    # Updates were taken (else the test compares nothing), and the seeds stayed apart.
    ckpts = [RunDirectory(t.out).load_latest()[1] for t in batch]
    learner = "dqn" if algo == "hybrid" else None  # the hybrid's DQN keeps its own counts
    assert all((c.state[learner] if learner else c.state)["n_updates"] > 0 for c in ckpts)
    w0, w1 = (c.tensors for c in ckpts[:2])
    weights = "q." if algo == "hybrid" else "agent."
    assert any(not torch.equal(w0[k], w1[k]) for k in w0 if k.startswith(weights))


def test_rows_that_cannot_batch_run_one_seed_per_task(tmp_path, tiny):
    tasks = plan_tasks(["vdn-snn", "mappo"], 5, tmp_path, preset=None, overrides=_settings(tiny))
    units = seed_batches(tasks, 2)
    batched = [u for u in units if isinstance(u, SeedBatchTask)]
    # vdn-snn's 5 seeds: batches of 2, 2, and a last seed alone; mappo, random, prior solo.
    assert [[t.seed for t in u.tasks] for u in batched] == [[0, 1], [2, 3]]
    assert sum(not isinstance(u, SeedBatchTask) for u in units) == 1 + 3 * 5
    assert unbatched_rows(["vdn-snn", "mappo", "random", "prior", "vdn+shield"]) == [
        "mappo",
        "random",
        "prior",
        "vdn+shield",
    ]


@pytest.mark.parametrize("value", ["0", "-2"])
def test_a_bad_seed_batch_is_one_line_and_exit_2(tmp_path, value):
    r = run_cli("compare", "--algos", "vdn", "--seed-batch", value, "--out", str(tmp_path / "c"))
    assert_clean_user_error(r, "--seed-batch")
    assert r.code == 2
    assert not (tmp_path / "c").exists()


#: A child process that runs the seed batch of the tasks in the JSON file argv[1].
_CHILD = """
import json, sys
from qnm_hw.evaluation.compare.tasks import RunTask, SeedBatchTask, run_seed_batch
tasks = [RunTask(**t) for t in json.load(open(sys.argv[1]))]
run_seed_batch(SeedBatchTask(tuple(tasks)))
"""


def test_a_killed_seed_batch_resumes_every_unfinished_seed(tmp_path, tiny):
    """SIGKILL once seed 1 has its episode-2 checkpoint; the rerun ends as three solo runs."""
    settings = _settings(tiny)
    settings["train"]["episodes"] = 4
    plan = lambda out: [  # noqa: E731
        t
        for t in plan_tasks(["vdn-dqn"], 3, out, preset=None, overrides=settings, eval_episodes=0)
        if t.algo == "vdn-dqn"
    ]
    batch = plan(tmp_path / "killed")
    spec = tmp_path / "tasks.json"
    spec.write_text(json.dumps([dataclasses.asdict(t) for t in batch]))
    proc = subprocess.Popen([sys.executable, "-c", _CHILD, str(spec)], cwd=ROOT)
    seed1 = RunDirectory(batch[1].out)
    assert kill_when(proc, lambda: "ep-000002" in seed1.checkpoint_tags(), "seed 1 at episode 2")
    proc.wait()
    assert not (Path(batch[1].out) / "trace.npz").exists()  # killed before seed 1 finished
    ends = run_seed_batch(SeedBatchTask(tuple(batch)))["runs"]
    statuses = [e["result"]["status"] for e in ends]
    assert set(statuses) <= {"resumed", "trained"} and statuses[1] == "resumed", statuses
    for task, killed in zip(plan(tmp_path / "solo"), batch, strict=True):
        run_task(task)
        assert_same_run(Path(task.out), Path(killed.out))


@pytest.mark.slow
def test_compare_with_a_seed_batch_through_the_cli(tmp_path, tiny):
    """The real CLI: the note on rows that run solo once, every run logged with its status."""
    import tomli_w

    cfg = tmp_path / "tiny.toml"
    cfg.write_text(tomli_w.dumps(_settings(tiny)))
    args = ["compare", "--algos", "vdn-dqn", "--seeds", "2", "--config", str(cfg)]
    r = run_cli(
        *args,
        "--jobs",
        "1",
        "--eval-episodes",
        "1",
        "--seed-batch",
        "2",
        "--out",
        str(tmp_path / "c"),
    )
    assert r.code == 0, r.stderr
    out = r.stdout + r.stderr
    assert out.count("random, prior run one seed per process") == 1, out
    records = [json.loads(x) for x in (tmp_path / "c" / RESULTS_FILE).read_text().splitlines()]
    assert {(x["algo"], x["seed"], x["status"]) for x in records} == {
        (a, k, "trained") for a in ("vdn-dqn", "random", "prior") for k in (0, 1)
    }
