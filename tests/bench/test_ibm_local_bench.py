"""bench.ibm_local_bench and bench.ibm_local_runs: their rows and counter sums."""

import pytest

from bench import ibm_local_bench as bench
from bench import ibm_local_runs as runs


def test_rows_give_wall_and_cpu_ratios_of_aer_noisy_over_ibm_local_and_the_old_way():
    fig = {
        "preset": "demo",
        "n_agents": 4,
        "shots": 500,
        "per_call_ms": {
            "ibm-local": {"wall": 100.0, "cpu": 30.0},
            "aer-noisy": {"wall": 50.0, "cpu": 20.0},
            "ibm-local before": {"wall": 20000.0, "cpu": 9000.0},
        },
    }
    got = bench.rows(fig)
    assert [(r["unit"], r["peer_name"]) for r in got] == [
        ("ms", "aer-noisy"),
        ("ms", "runtime's simulator per job"),
        ("ms CPU", "aer-noisy"),
        ("ms CPU", "runtime's simulator per job"),
    ]
    assert [r["ratio"] for r in got] == [0.5, 200.0, pytest.approx(2 / 3), 300.0]
    assert got[0]["case"] == "planner call, demo (4 agents, 500 shots): ibm-local vs aer-noisy"
    assert "3x" in got[0]["goal"] and got[1]["goal"] == ""
    del fig["per_call_ms"]["ibm-local before"]  # --old-repeats 0: no old-way rows
    assert [r["peer_name"] for r in bench.rows(fig)] == ["aer-noisy", "aer-noisy"]


def test_run_counters_are_summed_over_every_episode_row_of_every_file(tmp_path):
    header = ",".join(("episode", *runs.COUNTERS))
    (tmp_path / "a.csv").write_text(f"{header}\n0,0,1,2,3,40\n1,0,0,1,1,40\n")
    (tmp_path / "b.csv").write_text(f"{header}\n0,1,2,0,5,20\n")
    got = runs.sums([tmp_path / "a.csv", tmp_path / "b.csv"])
    assert got == {
        "episodes": 3.0,
        "quantum_failures": 1.0,
        "quantum_retries": 3.0,
        "quantum_failovers": 3.0,
        "failovers": 9.0,
        "circuit_executions": 100.0,
    }
