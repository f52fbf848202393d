"""The Ray executor on a local cluster: same folders as local, and a lost worker is retried."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

pytest.importorskip("ray")


@pytest.mark.slow
def test_ray_executor_retries_a_run_whose_worker_died(tmp_path, tiny, monkeypatch):
    from qnm_hw.evaluation.compare.runner import run_comparison
    from qnm_hw.evaluation.compare.tasks import run_task

    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    marker = tmp_path / "died-once"

    def die_once_then_run(task):
        # The first attempt of (random, seed 0) kills its worker process outright, as a crash
        # or an OOM kill would: Ray must notice the lost worker and run the task again.
        if task.algo == "random" and not marker.exists():
            marker.write_text(str(os.getpid()))
            os._exit(1)
        return run_task(task)

    seen = []
    result = run_comparison(
        ["random"],
        1,
        tmp_path / "cmp",
        episodes=2,
        executor="ray",
        jobs=2,
        overrides=tiny,
        on_result=seen.append,
        task_fn=die_once_then_run,
    )
    assert result["algos"] == ["random", "prior"]  # 2 tiny runs
    assert all(o.error is None for o in seen) and len(seen) == 2
    retried = next(o for o in seen if o.task.algo == "random")
    assert marker.exists() and retried.result["pid"] != int(marker.read_text())
    for algo in ("random", "prior"):
        run = Path(tmp_path / "cmp" / "runs" / algo / "seed-0")
        assert (run / "checkpoints" / "ep-000002").is_dir() and (run / "eval.csv").is_file()
    assert (tmp_path / "cmp" / "compare.json").is_file()


@pytest.mark.slow
def test_ray_executor_joins_an_existing_cluster(tmp_path, tiny, monkeypatch):
    """`ray start --head` here, then `--ray-address` runs the sweep on that cluster."""
    import ray

    from qnm_hw.evaluation.compare.runner import run_comparison

    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    with socket.socket() as s:  # a free port for the head node
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    temp = tempfile.mkdtemp(prefix="ray", dir="/tmp")  # short: Ray's socket paths are limited
    head = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "ray.scripts.scripts",
            "start",
            "--head",
            "--block",
            f"--port={port}",
            "--num-cpus=2",
        ]
        + ["--include-dashboard=false", f"--temp-dir={temp}", "--disable-usage-stats"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,  # its own process group: stopped below by its id, not `ray stop`
    )
    try:
        for line in head.stdout:  # the state: the head says it is up
            if "Ray runtime started" in line:
                break
        else:
            pytest.fail("ray start --head exited before the cluster was up")
        result = run_comparison(
            ["random"],
            1,
            tmp_path / "cmp",
            episodes=2,
            executor="ray",
            jobs=2,
            overrides=tiny,
            eval_episodes=1,
            ray_address=f"127.0.0.1:{port}",
        )
        assert not ray.is_initialized()  # the sweep disconnected; it did not own the cluster
        assert result["algos"] == ["random", "prior"]
        assert {r["status"] for r in result["runs"]} == {"trained"}
        assert head.poll() is None  # the cluster outlives the sweep that joined it
    finally:
        os.killpg(head.pid, signal.SIGTERM)
        try:
            head.wait(60)
        except subprocess.TimeoutExpired:
            os.killpg(head.pid, signal.SIGKILL)
            head.wait(30)
        head.stdout.close()
