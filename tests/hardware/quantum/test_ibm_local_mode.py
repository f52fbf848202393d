"""IBM's local testing mode at simulator speed: one simulator per backend, the fake device's
noise, and call timeouts that follow the measured job time."""

from __future__ import annotations

import copy
import csv
import math

import numpy as np
import pytest
from qiskit import QuantumCircuit
from qiskit.circuit import Parameter
from qiskit_aer import AerSimulator
from scipy import stats

from qnm_hw.hardware.quantum import ibm_runtime, load_backend
from qnm_hw.hardware.quantum.ibm_runtime import LocalSimulator
from qnm_hw.hardware.quantum.timing import MAX_TIMEOUT_S, JobClock, scaled_timeout_s
from tests.hardware.quantum.test_quantum_ibm_runtime import profile
from tests.runs.conftest import TINY_TOML


def ghz(n: int) -> QuantumCircuit:
    qc = QuantumCircuit(n)
    qc.h(0)
    for q in range(n - 1):
        qc.cx(q, q + 1)
    return qc


def g_test_p(counts: np.ndarray, probs: np.ndarray) -> float:
    """p-value of the G-test that ``counts`` were drawn from ``probs`` (0 where impossible)."""
    counts, probs = np.asarray(counts, dtype=np.float64), np.clip(probs, 0.0, None)
    probs = probs / probs.sum()
    if np.any((counts > 0) & (probs <= 0)):
        return 0.0
    seen = counts > 0
    g = 2.0 * float(np.sum(counts[seen] * np.log(counts[seen] / (counts.sum() * probs[seen]))))
    return float(stats.chi2.sf(g, int(np.count_nonzero(probs > 0)) - 1))


@pytest.fixture
def manila(tmp_path):
    return load_backend(profile(tmp_path, local_fake_backend="FakeManilaV2", mode="job", seed=7))


def test_local_mode_builds_one_simulator_and_noise_model_for_all_its_jobs(tmp_path, monkeypatch):
    """The real constructors run; they are only counted. A device's simulator is built by
    ``AerSimulator.from_backend`` (the runtime's default path calls it for every job; Aer's
    sampler also makes a bare, noiseless ``AerSimulator()`` it then drops, not counted)."""
    built: list[tuple[type, str]] = []
    noise: list[frozenset[int]] = []
    real_build, real_noise = AerSimulator.from_backend.__func__, ibm_runtime.noise_model_from_device

    def counted_build(cls, backend, **options):
        built.append((cls, backend.name))
        return real_build(cls, backend, **options)

    def counted_noise(device, **kwargs):
        noise.append(frozenset(kwargs["qubits"]))
        return real_noise(device, **kwargs)

    monkeypatch.setattr(AerSimulator, "from_backend", classmethod(counted_build))
    monkeypatch.setattr(ibm_runtime, "noise_model_from_device", counted_noise)
    be = load_backend(profile(tmp_path, local_fake_backend="FakeManilaV2", mode="batch"))
    once = [(LocalSimulator, "fake_manila")]
    assert built == once and noise == []
    for _ in range(3):
        assert be.sample_counts(ghz(2), shots=100).sum() == 100
    assert built == once  # the runtime built no simulator of the device for a job
    assert len(noise) == 1 and set(be.compile(ghz(2)).layout) <= noise[0]
    assert be.local.covered == noise[0] and len(noise[0]) < be.device.num_qubits
    # A circuit on more qubits grows the model once, to cover both.
    for _ in range(2):
        be.sample_counts(ghz(4), shots=100)
    assert len(noise) == 2 and noise[1] >= noise[0] | set(be.compile(ghz(4)).layout)
    assert built == once and be.job_clock.jobs == 5


def test_a_jobs_copy_of_the_simulator_shares_the_device_and_owns_its_options(manila):
    manila.sample_counts(ghz(2), shots=10)  # the noise model is built
    sim = manila.local
    clone = copy.deepcopy(sim)  # what the runtime does before every job
    assert clone is not sim and isinstance(clone, LocalSimulator)
    assert clone.target is sim.target and clone.options.noise_model is sim.options.noise_model
    clone.set_options(seed_simulator=11)
    assert clone.options.seed_simulator == 11 and sim.options.seed_simulator is None
    isa = manila.compile(ghz(2)).isa
    runs = [s.run(isa, shots=300, seed_simulator=5).result().get_counts() for s in (sim, clone)]
    assert runs[0] == runs[1]


def test_local_mode_samples_the_noisy_distribution_aer_computes(tmp_path, manila):
    """Aer's exact density-matrix distribution on the same fake device, within shot noise; and
    the runtime's own local simulator (built from the device per job) agrees with it too."""
    aer_prof = tmp_path / "aer-manila.toml"
    aer_prof.write_text(
        'name = "aer-manila"\nkind = "quantum"\nimplementation = "aer"\ndescription = "x"\n'
        '[options]\nmethod = "density_matrix"\ndevice = "FakeManilaV2"\nseed = 7\n'
    )
    aer = load_backend(aer_prof)
    qc = ghz(3)
    compiled = manila.compile(qc)
    assert compiled.layout == aer.compile(qc).layout  # same device, same transpiler seed
    exact = aer.probabilities(qc)[0]
    shots = 20000
    counts = manila.sample_counts(qc, shots=shots)[0]
    assert g_test_p(counts, exact) > 1e-3
    ideal = load_backend("aer-statevector").probabilities(qc)[0]
    assert g_test_p(counts, ideal) < 1e-9  # the test sees the device's noise

    from qiskit_ibm_runtime.executor_sampler import Sampler

    sampler = Sampler(mode=manila.device)  # the runtime's default: a simulator per job
    sampler.options.simulator.seed_simulator = 3
    result = sampler.run([(compiled.isa, None, shots)]).result()
    theirs = ibm_runtime._dense_counts(compiled.isa, result[0].data, 1)[0]
    assert g_test_p(theirs, exact) > 1e-3


def test_scaled_timeout_known_answers():
    assert scaled_timeout_s(30.0, None) == 30.0  # nothing measured yet: the configured one
    assert scaled_timeout_s(30.0, 0.2) == 30.0  # a fast job: the configured one is the floor
    assert scaled_timeout_s(30.0, 5.0) == 50.0  # ten times the expected job time
    assert scaled_timeout_s(30.0, 5.0, headroom=4.0) == 30.0
    assert scaled_timeout_s(30.0, 1e5) == MAX_TIMEOUT_S == 3600.0
    assert scaled_timeout_s(5000.0, 1e5) == 5000.0  # never below the configured one
    assert scaled_timeout_s(30.0, math.nan) == 30.0 and scaled_timeout_s(30.0, -1.0) == 30.0


def test_job_clock_expects_the_slowest_recent_cost_per_experiment():
    clock = JobClock(window=3)
    assert clock.expected_s() is None and clock.expected_s(10) is None
    clock.record(4, 2.0)  # 0.5 s per experiment
    clock.record(10, 1.0)  # 0.1 s per experiment
    assert clock.expected_s(2) == 1.0  # the slowest rate, 0.5 s, times 2
    assert clock.expected_s() == 5.0  # like the largest recent job: 10 experiments
    clock.record(10, 1.0)
    clock.record(10, 1.0)  # the 0.5 s/experiment job leaves the window
    assert clock.jobs == 3 and clock.expected_s() == pytest.approx(1.0)
    with pytest.raises(ValueError):
        JobClock(window=0)


def test_a_backends_timeout_follows_its_measured_jobs(manila):
    assert manila.call_timeout_s(30.0) == 30.0  # no job yet
    theta = Parameter("t")
    qc = QuantumCircuit(1)
    qc.rx(theta, 0)
    manila.sample_counts(qc, [[0.1], [0.2], [0.3], [0.4]], shots=50)
    assert manila.job_clock.jobs == 1 and manila.call_timeout_s(30.0) == 30.0  # a fast job
    manila.job_clock.record(4, 20.0)  # as a loaded laptop would measure a job: 5 s each
    assert manila.call_timeout_s(30.0) == 200.0 and manila.call_timeout_s(30.0, 1) == 50.0


@pytest.mark.slow
def test_cli_trains_and_evaluates_on_ibm_local_without_quantum_failures(tmp_path, cli):
    """The shipped ``ibm-local`` profile (FakeTorino): no failures, retries or timeouts."""
    tiny = (
        TINY_TOML.replace("max_cycles = 20", "max_cycles = 8")
        .replace("demo_episodes = 1", "demo_episodes = 0")
        .replace("pretrain_updates = 10", "pretrain_updates = 0")
        .format(quantum="aer-statevector", neuro="torch-lif", episodes=1)
    )
    (tmp_path / "tiny.toml").write_text(tiny)
    run = tmp_path / "run"
    common = ("--quantum", "ibm-local")
    res = cli("train", "--config", str(tmp_path / "tiny.toml"), *common, "--out", str(run))
    assert res.code == 0, res.stderr
    res = cli("evaluate", "--run", str(run), *common, "--episodes", "1")
    assert res.code == 0, res.stderr
    files = [run / "metrics.csv", run / "eval.csv", run / "evaluations" / "ibm-local+torch-lif.csv"]
    rows = []
    for path in files:
        with open(path, newline="") as fh:
            rows += list(csv.DictReader(fh))
    assert len(rows) == 3
    for key in ("quantum_failures", "quantum_retries"):  # a timeout is a retry, then a failure
        assert sum(float(r[key]) for r in rows) == 0, key
    assert all(float(r["circuit_executions"]) > 0 for r in rows)  # the planner did run there


def test_pubs_of_different_shot_counts_run_as_one_job_per_count(manila):
    """IBM's Sampler takes one shot count a job (``All pubs must have the same number of
    shots``): the PUBs of each count run as a job of their own, their counts in the PUBs' order."""
    qc = ghz(3)
    counts = manila.run_pubs([(qc, None, 40), (qc, None, 25), (qc, None, 40)])
    assert [int(c.sum()) for c in counts] == [40, 25, 40]
    assert all(c.shape == (1, 8) for c in counts)
