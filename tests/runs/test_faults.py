"""Backends that fail, hang or return garbage: retry, fail over to the prior, finish the run."""

import csv

from qnm_hw.core import registry
from qnm_hw.core.config import load_config
from qnm_hw.runs.driver import train
from tests.runs.conftest import write_tiny

FLAKY_QUANTUM = """name = "flaky-q"
kind = "quantum"
implementation = "faulty-quantum"
[options]
inner = "aer-statevector"
fail_rate = 0.35
hang_rate = 0.1
malformed_rate = 0.15
hang_s = 0.6
fault_seed = 3
"""

FLAKY_NEURO = """name = "flaky-n"
kind = "neuromorphic"
implementation = "faulty-neuro"
[options]
inner = "nengo-cpu"
fail_rate = 0.2
fault_seed = 5
"""


def _run(tmp_path, quantum, neuro, episodes=2, timeout_s=0.3):
    cfg = write_tiny(tmp_path / "c.toml", quantum=str(quantum), neuro=str(neuro), episodes=episodes)
    config = load_config(
        config_file=cfg,
        overrides={
            "out": str(tmp_path / "run"),
            "quantum": {"mitigation": []},
            "safety": {"timeout_s": timeout_s, "retries": 1},
        },
    )
    train(config)
    with open(tmp_path / "run" / "metrics.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def test_quantum_faults_are_retried_then_failed_over(tmp_path):
    prof = tmp_path / "flaky-q.toml"
    prof.write_text(FLAKY_QUANTUM)
    rows = _run(tmp_path, prof, "torch-lif")
    assert len(rows) == 2  # the run completed every episode
    total = lambda key: sum(float(r[key]) for r in rows)  # noqa: E731
    assert total("quantum_retries") > 0
    assert total("quantum_failures") > 0
    assert total("failovers") >= total("quantum_failures")
    # A failed planning step still leaves every agent acting.
    assert all(float(r["coverage"]) > 0 for r in rows)


def test_neuromorphic_runner_failure_fails_over_to_the_prior(tmp_path):
    prof = tmp_path / "flaky-n.toml"
    prof.write_text(FLAKY_NEURO)
    # Failures here are raised, not hangs: a timeout far above any call's duration keeps a
    # loaded machine's slow calls from counting as quantum retries.
    rows = _run(tmp_path, "aer-statevector", prof, timeout_s=60.0)
    assert len(rows) == 2
    assert sum(float(r["quantum_retries"]) for r in rows) == 0
    assert sum(float(r["neuro_failures"]) for r in rows) > 0


def test_faulty_profile_needs_an_available_inner_backend(tmp_path):
    prof = tmp_path / "f.toml"
    prof.write_text(FLAKY_NEURO.replace('"nengo-cpu"', '"loihi"'))
    avail = registry.availability(registry.load_profile(prof))
    assert not avail.ok and "NxSDK" in avail.reason
