import numpy as np
import pytest
from qiskit import QuantumCircuit, transpile
from qiskit.circuit import Parameter
from qiskit.quantum_info import SparsePauliOp, SuperOp
from qiskit_aer import AerSimulator
from qiskit_aer.noise import NoiseModel, ReadoutError
from qiskit_aer.noise.device import basic_device_gate_errors

from qnm_hw.core.errors import ConfigError, ValidationError
from qnm_hw.hardware.mitigation import Stack, as_stack
from qnm_hw.hardware.quantum import QuantumBackend, load_backend
from qnm_hw.hardware.quantum.aer import (
    AerBackend,
    SerialisedOnceNoiseModel,
    gate_channels,
    noise_model_from_device,
)
from qnm_hw.hardware.quantum.ansatz import qaoa_ansatz
from qnm_hw.hardware.quantum.devices import BAD_EDGE, BAD_QUBIT, default_device, fake_device


def x_on(qubits, n):
    qc = QuantumCircuit(n)
    for q in qubits:
        qc.x(q)
    return qc


def test_profiles_build_aer_backends(sv_backend, noisy_backend):
    assert isinstance(sv_backend, AerBackend) and isinstance(sv_backend, QuantumBackend)
    assert sv_backend.kind == "quantum" and sv_backend.options.method == "statevector"
    assert noisy_backend.options.method == "density_matrix"
    assert noisy_backend.target.num_qubits == 10
    assert sv_backend.default_shots == 500


def test_bit_order_is_qiskit_qubit_zero_rightmost(sv_backend):
    counts = sv_backend.sample(x_on([0], 3), shots=50)
    assert counts == [{"001": 50}]
    probs = sv_backend.probabilities(x_on([1], 3))
    assert probs.shape == (1, 8) and probs[0, 2] == pytest.approx(1.0)


def test_uniform_superposition_sampling_and_exact(sv_backend):
    qc = QuantumCircuit(6)
    qc.h(range(6))
    np.testing.assert_allclose(sv_backend.probabilities(qc), 1 / 64, atol=1e-12)
    counts = sv_backend.sample_counts(qc, shots=64000)
    assert counts.shape == (1, 64) and counts.sum() == 64000
    assert np.abs(counts / 64000 - 1 / 64).max() < 0.006


def test_batch_of_parameter_sets_is_one_pub(sv_backend):
    theta = Parameter("t")
    qc = QuantumCircuit(1)
    qc.ry(theta, 0)
    vals = np.array([[0.0], [np.pi], [np.pi / 2]])
    probs = sv_backend.probabilities(qc, vals)
    np.testing.assert_allclose(probs, [[1, 0], [0, 1], [0.5, 0.5]], atol=1e-12)
    dicts = sv_backend.sample(qc, vals[:2], shots=10)
    assert dicts == [{"0": 10}, {"1": 10}]
    # Qiskit-PUB form, several PUBs in one job
    out = sv_backend.run_pubs([(qc, vals[:2], 20), x_on([0, 1], 2)], shots=30)
    assert out[0].tolist() == [[20, 0], [0, 20]] and out[1].tolist() == [[0, 0, 0, 30]]


def test_compile_is_cached_per_template(sv_backend, noisy_backend):
    t = qaoa_ansatz().template
    for be in (sv_backend, noisy_backend):
        assert be.compile(t) is be.compile(t)
        assert be.compile(t.copy()) is be.compile(t)  # same structure -> same entry


def test_circuit_with_its_own_measurements_is_used_as_given(sv_backend):
    qc = QuantumCircuit(2, 1)
    qc.x(1)
    qc.measure(1, 0)
    assert sv_backend.sample(qc, shots=5) == [{"1": 5}]


def test_noise_adaptive_layout_avoids_the_bad_qubit_and_edge(noisy_backend):
    compiled = noisy_backend.compile(qaoa_ansatz().template)
    layout = compiled.layout[:6]
    assert BAD_QUBIT not in layout
    used_edges = set()
    isa = compiled.isa
    for inst in isa.data:
        if inst.operation.num_qubits == 2:
            used_edges.add(tuple(sorted(isa.find_bit(q).index for q in inst.qubits)))
    assert tuple(sorted(BAD_EDGE)) not in used_edges
    assert all(BAD_QUBIT not in e for e in used_edges)
    assert len(used_edges) == 5  # a 6-chain: no SWAPs were needed


def test_noisy_exact_probabilities_are_the_mean_of_counts(noisy_backend):
    qc = QuantumCircuit(3)
    qc.h(0)
    qc.cx(0, 1)
    qc.cx(1, 2)
    exact = noisy_backend.probabilities(qc)[0]
    counts = noisy_backend.sample_counts(qc, shots=40000)[0] / 40000
    assert np.abs(exact - counts).max() < 0.01
    assert exact[1:7].sum() > 0.01  # noise (readout included) leaks out of |000>,|111>


def _noisy_ghz_probabilities(device, noise_model):
    """Aer's density-matrix probabilities of qubits 0, 1, 2, 9 after a GHZ-like circuit on the
    device's own layout, under ``noise_model``."""
    qc = QuantumCircuit(10)
    qc.h(0)
    for a, b in [(0, 1), (1, 2), (0, 9)]:
        qc.cx(a, b)
    isa = transpile(qc, target=device.target, optimization_level=0, initial_layout=range(10))
    isa.save_probabilities([0, 1, 2, 9])
    sim = AerSimulator(method="density_matrix", noise_model=noise_model)
    return sim.run(isa).result().data()["probabilities"]


def test_kraus_noise_model_equals_from_backend():
    device = default_device()
    fast = noise_model_from_device(device)
    ref = noise_model_from_device(device, as_kraus=False)
    np.testing.assert_allclose(
        _noisy_ghz_probabilities(device, fast), _noisy_ghz_probabilities(device, ref), atol=1e-8
    )


@pytest.mark.parametrize("relax", [True, False])
@pytest.mark.parametrize("device", ["default", "FakeManilaV2"])
def test_gate_channels_are_qiskit_aers_composed_errors(device, relax):
    """Each part made a channel, then composed: qiskit-aer's composed error, channel by channel."""
    target = (default_device() if device == "default" else fake_device(device)).target
    ours = gate_channels(target, relax)
    ref = basic_device_gate_errors(target=target, thermal_relaxation=relax)
    assert [(n, tuple(q)) for n, q, _ in ours] == [(n, tuple(q)) for n, q, _ in ref]
    assert {n for n, _, _ in ours} >= {"sx", "x"} and any(len(q) == 2 for _, q, _ in ours)
    for (_, _, ch), (_, _, err) in zip(ours, ref, strict=True):
        np.testing.assert_allclose(ch.data, SuperOp(err).data, atol=1e-12)


def test_gate_channels_without_qiskit_aers_private_parts_are_its_composed_errors(monkeypatch):
    """Another qiskit-aer (the two private functions gone): the same channels, the slow way."""
    import qnm_hw.hardware.quantum.aer as aer

    target = default_device().target
    fast = gate_channels(target, True)
    monkeypatch.setattr(aer, "_device_depolarizing_error", None)
    slow = gate_channels(target, True)
    assert [(n, tuple(q)) for n, q, _ in slow] == [(n, tuple(q)) for n, q, _ in fast]
    for (_, _, a), (_, _, b) in zip(slow, fast, strict=True):
        np.testing.assert_allclose(a.data, b.data, atol=1e-12)


def test_noise_model_of_the_used_qubits_is_the_whole_models_on_them():
    """``qubits=``: the errors a circuit on those qubits meets, and no others."""
    device = default_device()
    whole = _noisy_ghz_probabilities(device, noise_model_from_device(device))
    used = noise_model_from_device(device, qubits={0, 1, 2, 9})
    np.testing.assert_allclose(_noisy_ghz_probabilities(device, used), whole, atol=1e-12)
    assert sorted(used.noise_qubits) == [0, 1, 2, 9]  # gate and readout errors
    # Leaving out a qubit the circuit uses drops its errors: the distribution changes.
    short = noise_model_from_device(device, qubits={0, 1, 2})
    assert np.abs(_noisy_ghz_probabilities(device, short) - whole).max() > 1e-3


def test_noise_model_is_serialised_once_across_runs(monkeypatch):
    """Aer serialises its noise model on every run (qiskit-aer #2379); ours only once."""
    backend = load_backend("aer-noisy")
    calls = []
    plain = NoiseModel.to_dict

    def counting(self, serializable=False):
        calls.append(serializable)
        return plain(self, serializable)

    monkeypatch.setattr(NoiseModel, "to_dict", counting)
    qc = QuantumCircuit(2)
    qc.h(0)
    qc.cx(0, 1)
    first = backend.probabilities(qc)
    for _ in range(3):
        np.testing.assert_array_equal(backend.probabilities(qc), first)
    assert calls == [True]


def test_serialised_noise_model_follows_changes():
    nm = noise_model_from_device(default_device())
    fresh = lambda: NoiseModel.to_dict(nm, serializable=True)  # noqa: E731 - the uncached form
    before = nm.to_dict(serializable=True)
    assert before == fresh() and nm.to_dict(serializable=True) is before
    nm.add_readout_error(ReadoutError([[0.5, 0.5], [0.5, 0.5]]), [3])
    after = nm.to_dict(serializable=True)
    assert after == fresh() and after != before
    nm.reset()
    assert nm.to_dict(serializable=True) == {"errors": []}


def test_stock_noise_model_holds_the_same_errors_and_is_serialised_every_run():
    """``serialise_once=False`` (the lever's other side): Aer's class, the same channel."""
    device = default_device()
    ours = noise_model_from_device(device)
    stock = noise_model_from_device(device, serialise_once=False)
    assert type(stock) is NoiseModel and isinstance(ours, SerialisedOnceNoiseModel)
    assert stock.to_dict(serializable=True) is not stock.to_dict(serializable=True)
    np.testing.assert_array_equal(
        _noisy_ghz_probabilities(device, stock), _noisy_ghz_probabilities(device, ours)
    )


def test_fake_device_profile_option(tmp_path):
    prof = tmp_path / "aer-fake.toml"
    prof.write_text(
        'name = "aer-fake"\nkind = "quantum"\nimplementation = "aer"\ndescription = "x"\n'
        '[options]\nmethod = "density_matrix"\ndevice = "FakeManilaV2"\n'
    )
    be = load_backend(prof)
    assert be.target.num_qubits == 5
    assert be.sample_counts(x_on([0], 2), shots=200)[0, 1] > 150


def test_calibration_record_device(tmp_path):
    record = {
        "num_qubits": 3,
        "coupling_map": [[0, 1], [1, 2]],
        "readout_confusion": [[[0.9, 0.2], [0.1, 0.8]]] * 3,
        "gate_errors": {"sx": [1e-4] * 3, "cx": {"0-1": 0.01, "1-2": 0.02}},
    }
    import json

    (tmp_path / "cal.json").write_text(json.dumps(record))
    prof = tmp_path / "aer-cal.toml"
    prof.write_text(
        'name = "aer-cal"\nkind = "quantum"\nimplementation = "aer"\ndescription = "x"\n'
        f'[options]\nmethod = "density_matrix"\ndevice = "{tmp_path / "cal.json"}"\n'
    )
    be = load_backend(prof)
    p = be.probabilities(x_on([], 1))[0]
    np.testing.assert_allclose(p, [0.9, 0.1], atol=1e-6)  # readout confusion applied
    np.testing.assert_allclose(be.readout_confusions([2])[0], [[0.9, 0.2], [0.1, 0.8]])


def test_bad_profile_options_are_config_errors(tmp_path):
    prof = tmp_path / "bad.toml"
    prof.write_text(
        'name = "bad"\nkind = "quantum"\nimplementation = "aer"\ndescription = "x"\n'
        '[options]\nmethod = "statevector"\nshotz = 5\n'
    )
    with pytest.raises(ConfigError, match="shotz"):
        load_backend(prof)
    prof.write_text(
        'name = "bad"\nkind = "quantum"\nimplementation = "aer"\ndescription = "x"\n'
        '[options]\ndevice = "Mars"\n'
    )
    with pytest.raises(ConfigError, match="Mars"):
        load_backend(prof)


@pytest.fixture
def guarded(sv_backend, monkeypatch):
    """The backend, with execution and compilation made to fail loudly if reached."""

    def boom(*a, **k):
        raise AssertionError("compute was spent before validation")

    monkeypatch.setattr(type(sv_backend), "_run_counts", boom)
    monkeypatch.setattr(type(sv_backend), "_run_probabilities", boom)
    monkeypatch.setattr(type(sv_backend), "pass_manager", boom)
    return sv_backend


def ry_circuit():
    qc = QuantumCircuit(2, name="ry2")
    qc.ry(Parameter("a"), 0)
    qc.ry(Parameter("b"), 1)
    return qc


@pytest.mark.parametrize(
    "call, needle",
    [
        (lambda b: b.sample(ry_circuit(), [[0.1, np.nan]]), "finite"),
        (lambda b: b.sample(ry_circuit(), [[0.1, 0.2, 0.3]]), "2 parameters"),
        (lambda b: b.sample(ry_circuit()), "no parameter_values"),
        (lambda b: b.sample(ry_circuit(), [0.1, 0.2], shots=0), "positive"),
        (lambda b: b.sample(ry_circuit(), [0.1, 0.2], shots=-5), "positive"),
        (lambda b: b.sample(ry_circuit(), [0.1, 0.2], shots=2.5), "positive"),
        (lambda b: b.sample(QuantumCircuit(b.target.num_qubits + 1)), "qubits"),
        (lambda b: b.sample("not a circuit"), "QuantumCircuit"),
        (lambda b: Stack().execute(b, ry_circuit(), SparsePauliOp("ZZZ"), [0, 0]), "unknown"),
        (lambda b: Stack().execute(b, ry_circuit(), np.ones(3), [0, 0]), "length"),
        (
            lambda b: as_stack(("pec",)).execute(b, ry_circuit(), SparsePauliOp("ZZ"), [0, 0]),
            "unknown mitigation",
        ),
        (lambda b: b.run_pubs([]), "no PUBs"),
        (lambda b: b.run_pubs([(ry_circuit(), [[0.0, 0.0]], 0)]), "positive"),
    ],
)
def test_bad_inputs_fail_before_any_compute(guarded, call, needle):
    with pytest.raises(ValidationError, match=needle):
        call(guarded)


def test_aer_sampling_matches_the_exact_distribution_multinomial_draws_from(tmp_path):
    prof = tmp_path / "aer-noisy-aersampling.toml"
    prof.write_text(
        'name = "aer-noisy-aersampling"\nkind = "quantum"\nimplementation = "aer"\n'
        'description = "x"\n[options]\nmethod = "density_matrix"\ndevice = "default"\n'
        'sampling = "aer"\nmax_parallel_threads = 1\n'
    )
    be = load_backend(prof)
    qc = QuantumCircuit(3)
    qc.h(0)
    qc.cx(0, 1)
    qc.cx(1, 2)
    exact = be.probabilities(qc)[0]
    aer_counts = be.sample_counts(qc, shots=40000)[0] / 40000  # Aer's own sampling
    assert np.abs(exact - aer_counts).max() < 0.01


def test_mid_circuit_measurement_is_sampled_by_aer(sv_backend):
    qc = QuantumCircuit(1, 2)
    qc.x(0)
    qc.measure(0, 0)
    qc.x(0)
    qc.measure(0, 1)
    assert sv_backend.sample(qc, shots=20) == [{"01": 20}]
    with pytest.raises(ValidationError, match="final"):
        sv_backend.probabilities(qc)
