"""Seed batches (``compare --seed-batch``): each seed's run is bit for bit the solo run's."""

from __future__ import annotations

import csv
import json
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
from tests.conftest import assert_clean_user_error, kill_when, run_cli, start_cli

#: The rows whose learners batch their updates across seeds (the VDN family).
BATCHED = ("vdn-snn", "vdn-dqn", "vdn", "qmix")


def _settings(tiny: dict) -> dict:
    """Tiny forest, torch-lif decisions, updates from the first episode, 3 episodes."""
    train = {**tiny["train"], "episodes": 3, "batch_size": 8, "checkpoint_every": 1}
    return {**tiny, "train": train, "neuro": {"backend": "torch-lif"}}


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
def test_a_seed_batch_writes_each_seed_as_its_solo_run(tmp_path, tiny, algo):
    solo = _plan(algo, tmp_path / "solo", tiny)
    batch = _plan(algo, tmp_path / "batch", tiny)
    for task in solo:
        assert run_task(task)["status"] == "trained"
    ends = run_seed_batch(SeedBatchTask(tuple(batch)))["runs"]
    assert [e["result"]["status"] for e in ends] == ["trained"] * 3, ends
    for s, b in zip(solo, batch, strict=True):
        assert_same_run(Path(s.out), Path(b.out))
    # Updates were taken: the learners' counters moved (else the test compares nothing).
    ckpt = RunDirectory(batch[0].out).load_latest()[1]
    assert ckpt.state["n_updates"] > 0


def test_the_batch_is_not_a_stacked_copy_of_one_seed(tmp_path, tiny):
    """Seeds stay apart: each seed's weights differ from the others' (per-seed streams)."""
    batch = _plan("vdn-snn", tmp_path / "batch", tiny)
    run_seed_batch(SeedBatchTask(tuple(batch)))
    weights = [RunDirectory(t.out).load_latest()[1].tensors["agent.w_h"] for t in batch]
    assert not torch.equal(torch.as_tensor(weights[0]), torch.as_tensor(weights[1]))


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


def test_a_killed_seed_batch_resumes_every_unfinished_seed(tmp_path, tiny):
    """SIGKILL once seed 1 has a checkpoint; the rerun finishes all three as solo runs would."""
    import tomli_w

    settings = _settings(tiny)
    settings["train"]["episodes"] = 4
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(tomli_w.dumps(settings))
    args = ["compare", "--algos", "vdn-dqn", "--seeds", "3", "--config", str(cfg)]
    args += ["--jobs", "1", "--eval-episodes", "1", "--seed-batch", "3"]
    killed = tmp_path / "killed"
    proc = start_cli(*args, "--out", str(killed))
    seed1 = RunDirectory(killed / "runs" / "vdn-dqn" / "seed-1")
    assert kill_when(proc, lambda: "ep-000002" in seed1.checkpoint_tags(), "seed 1 at episode 2")
    result = run_cli(*args, "--out", str(killed))
    assert result.code == 0, result.stderr
    assert "random, prior run one seed per process" in result.stdout + result.stderr
    records = [json.loads(x) for x in (killed / RESULTS_FILE).read_text().splitlines() if x]
    vdn = {r["seed"]: r["status"] for r in records if r["algo"] == "vdn-dqn"}
    assert set(vdn) == {0, 1, 2} and "resumed" in vdn.values(), vdn
    straight = _plan_from(cfg, tmp_path / "straight")
    for task in straight:
        run_task(task)
        assert_same_run(Path(task.out), killed / "runs" / "vdn-dqn" / f"seed-{task.seed}")


def _plan_from(cfg: Path, out: Path):
    tasks = plan_tasks(["vdn-dqn"], 3, out, preset=None, config_file=cfg, eval_episodes=1)
    return [t for t in tasks if t.algo == "vdn-dqn"]
