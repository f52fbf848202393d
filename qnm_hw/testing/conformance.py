"""Conformance checks every backend implementation must pass.

As Nengo runs one test suite on every simulator and PettingZoo ships ``parallel_api_test``::

    from qnm_hw.testing.conformance import check_quantum_backend, check_neuromorphic_backend
    check_quantum_backend("my-device")            # raises AssertionError naming the failure
    check_neuromorphic_backend("my-chip")        # a profile name, a Backend instance or class

Quantum: Qiskit bit order (qubit 0 rightmost), batch shapes, counts that sum to the shots,
known-answer distributions (exact backends to 1e-9, sampled ones within 5 sigma on ideal
simulators and by the dominant outcome on noisy ones), validation before any compute, and the
hardware truth (:func:`check_hardware_truth`): one object with a Target, confusions and a
fingerprint; applying a calibration record changes the Target's errors and the confusions of
the qubits it measured and clears the compile cache; an ideal simulator refuses a record.
Neuromorphic: decision shapes and types, argmax decoding, agreement with the torch-lif
reference (spike counts equal on exact simulators, argmax agreement above a floor on
discretised ones), the inhibitory guard silencing an unsafe action, and weight updates.

Algorithms (:func:`check_algorithm`, run by the test suite on every registered algorithm), on a
tiny forest: act / observe shapes (one in-range int action per agent, action distributions,
finite losses); checkpoint -> restore through a real run directory giving the same next actions
with exploration on (so the RNG states travel too); greedy determinism (two instances built from
the same config take the same greedy actions); the cost channel (the episode's violations and
violation rate reported as finite numbers, so every algorithm is ranked on safety alike).
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import torch
from qiskit import QuantumCircuit
from qiskit.circuit import Parameter

from qnm_hw.algorithms.base import Algorithm, EnvSpec, Transition
from qnm_hw.algorithms.registry import load_algorithm
from qnm_hw.core.config import RunConfig, load_config
from qnm_hw.core.errors import ConfigError, ValidationError
from qnm_hw.core.registry import BackendLike
from qnm_hw.env.config import TINY_KWARGS
from qnm_hw.env.layout import ACTIONS, OBS_DIM, OBS_LAYOUT
from qnm_hw.hardware import neuromorphic, quantum
from qnm_hw.hardware.neuromorphic import NetworkSpec
from qnm_hw.hardware.neuromorphic.dynamics import window_params
from qnm_hw.hardware.neuromorphic.nir_io import read_spec, write_spec
from qnm_hw.hardware.quantum.truth import HardwareTruth, two_qubit_gate
from qnm_hw.hardware.record_schema import RECORD_FORMAT, RECORD_VERSION, QuantumRecord
from qnm_hw.hardware.records import RecordSource, new_record
from qnm_hw.runs.directory import RunDirectory
from qnm_hw.runs.driver import EPISODE_COLUMNS, env_spec, make_env, run_episode
from qnm_hw.spiking.guard import default_guard


def _q_backend(backend):
    """A profile name or path, a backend class or an instance -> the backend."""
    return quantum.load_backend(backend)


def check_quantum_backend(
    backend: BackendLike, *, shots: int = 2000, noisy: bool | None = None
) -> None:
    """Run the quantum conformance checks on a backend (instance, profile name or path).

    Args:
        backend: A :class:`~qnm_hw.hardware.quantum.backend.QuantumBackend`, its class or a profile.
        shots: Shots for the sampled checks.
        noisy: Whether outcomes may deviate beyond shot noise (default: from the profile's
            ``device`` option: anything but "none" is noisy).
    """
    b = _q_backend(backend)
    if noisy is None:
        noisy = not b.truth.ideal
    check_hardware_truth(b)
    # Bit order: X on qubit 0 of 3 reads "001".
    qc = QuantumCircuit(3)
    qc.x(0)
    (counts,) = b.sample(qc, shots=shots)
    assert sum(counts.values()) == shots, "counts must sum to the shots"
    assert all(len(k) == 3 and set(k) <= {"0", "1"} for k in counts), "bitstrings of 3 bits"
    assert max(counts, key=counts.get) == "001", f"qubit 0 must be the rightmost bit: {counts}"
    # A batch of parameter sets in one call: RY(theta) on qubit 0.
    theta = Parameter("t")
    ry = QuantumCircuit(1)
    ry.ry(theta, 0)
    values = np.array([[0.0], [math.pi], [math.pi / 2]])
    batch = b.sample(ry, values, shots=shots)
    assert len(batch) == 3, "one counts dict per parameter set"
    p1 = [c.get("1", 0) / shots for c in batch]
    tol = 0.15 if noisy else 5 * math.sqrt(0.25 / shots)
    for got, want in zip(p1, (0.0, 1.0, 0.5), strict=True):
        assert abs(got - want) <= tol + 1e-12, f"RY batch: P(1) {p1}, expected (0, 1, 0.5)"
    if b.exact:
        probs = b.probabilities(ry, values)
        np.testing.assert_allclose(probs.sum(axis=1), 1.0, atol=1e-9)
        # Exact: the ideal distribution to 1e-9; noisy-exact (density matrix): close to it.
        np.testing.assert_allclose(
            probs, [[1, 0], [0, 1], [0.5, 0.5]], atol=0.15 if noisy else 1e-9
        )
    else:
        try:
            b.probabilities(ry, values)
        except ValidationError:
            pass  # the documented refusal of a sampling-only backend
        else:
            raise AssertionError("a backend without exact probabilities must refuse, clearly")
    # Validation happens before compute, with our error type.
    for bad_values, bad_shots in (
        (np.array([[np.nan]]), shots),
        (np.zeros((2, 2)), shots),
        (values, 0),
    ):
        try:
            b.sample(ry, bad_values, shots=bad_shots)
        except ValidationError:
            continue
        raise AssertionError(f"bad input accepted: values {bad_values.shape}, shots {bad_shots}")


def _test_record(b, qubit: int, edge: tuple[int, int] | None) -> QuantumRecord:
    """A valid record for ``b`` that measured one qubit's readout and one edge's gate error."""
    rec = new_record(b)
    assert isinstance(rec, QuantumRecord), "a quantum backend's new record is a QuantumRecord"
    confusion = list(rec.readout_confusion)
    confusion[qubit] = [[0.83, 0.21], [0.17, 0.79]]
    gate_errors = dict(rec.gate_errors)
    gate = two_qubit_gate(b.device_truth.target)
    if edge is not None and gate is not None:
        gate_errors[gate] = {**gate_errors[gate], f"{edge[0]}-{edge[1]}": 0.123}
    return rec.merged(
        readout_confusion=confusion,
        readout_qubits=[qubit],
        gate_errors=gate_errors,
        sources={"readout_confusion": "measured", "gate_errors": "measured"},
    )


def _ideal_record(b) -> QuantumRecord:
    """A record an ideal simulator must refuse: its qubits with perfect readout, no edges."""
    n = b.truth.num_qubits
    return QuantumRecord(
        format=RECORD_FORMAT,
        format_version=RECORD_VERSION,
        backend=b.name,
        implementation=b.profile.implementation,
        fingerprint="0" * 64,
        created="(conformance)",
        versions={},
        num_qubits=n,
        coupling_map=[],
        readout_confusion=[[[1.0, 0.0], [0.0, 1.0]]] * n,
    )


def check_hardware_truth(b) -> None:
    """The hardware-truth checks of :func:`check_quantum_backend` (see module docstring)."""
    truth = b.truth
    assert isinstance(truth, HardwareTruth), "backend.truth must be a HardwareTruth"
    assert b.target is truth.target, "backend.target is the truth's Target"
    assert len(truth.fingerprint) == 64, "the truth has a SHA-256 fingerprint"
    conf = np.asarray(truth.confusions)
    assert conf.shape == (truth.num_qubits, 2, 2), "one 2x2 confusion per physical qubit"
    np.testing.assert_allclose(conf.sum(axis=1), 1.0, atol=1e-6)
    qc = QuantumCircuit(2)
    qc.h(0)
    qc.cx(0, 1)
    before = b.compile(qc)
    if truth.ideal:
        try:
            b.apply_record(_ideal_record(b))
        except ConfigError:
            return
        raise AssertionError("an ideal simulator must refuse a calibration record")
    had, had_source = b.record, b.calibration
    q = before.measured_qubits[0]
    edge = tuple(sorted(before.layout[:2])) if two_qubit_gate(truth.target) else None
    if edge is not None and edge not in truth.edges():
        edge = truth.edges()[0]
    rec = _test_record(b, q, edge)
    b.apply_record(rec, RecordSource.in_memory(rec, "(conformance)"))
    try:
        assert b.record is rec and b.truth.provenance["readout_confusion"] == "measured"
        assert b.calibration is not None and b.calibration.path == "(conformance)"
        np.testing.assert_allclose(b.readout_confusions([q])[0], [[0.83, 0.21], [0.17, 0.79]])
        assert abs(b.target["measure"][(q,)].error - 0.19) < 1e-9, "Target readout error"
        if edge is not None:
            gate = two_qubit_gate(b.target)
            assert abs(b.target[gate][edge].error - 0.123) < 1e-9, "Target edge error"
        assert b.compile(qc) is not before, "applying a record must clear the compile cache"
        assert b.device_truth.error("measure", (q,)) != 0.19, "the device truth is unchanged"
    finally:
        b.clear_record()
        if had is not None:
            b.apply_record(had, had_source)


def _twin_counts(backend, spec, x) -> np.ndarray:
    """Output spike counts of the backend's declared dynamics (its twin) in float64."""
    with torch.no_grad():
        r = backend.dynamics().window(window_params(spec), torch.from_numpy(x).double(), spec)
    return r.out_counts.numpy()


def _conformance_spec(n_in: int, seed: int) -> NetworkSpec:
    """A random network with non-zero biases and synaptic offsets (NIR Affine biases)."""
    rng = np.random.default_rng(seed)
    spec = NetworkSpec.random(n_in, 32, 9, seed=seed)
    return spec.replace(
        c_hidden=rng.normal(0.0, 0.3, 32).astype(np.float32),
        c_out=rng.normal(0.0, 0.4, 9).astype(np.float32),
    )


def check_neuromorphic_backend(backend: BackendLike, *, n_agents: int = 8) -> None:
    """Run the neuromorphic conformance checks on a backend (instance or profile).

    A backend executes what it declares: its spike counts equal those of its own
    :meth:`~qnm_hw.hardware.neuromorphic.backend.NeuromorphicBackend.dynamics` (Nengo's LIF for
    Nengo backends, the bit-exact twin for the Loihi emulator) on a network with non-zero biases
    and offsets, before and after a NIR round trip; weight updates act as a rebuild; the guard
    silences a move into an adjacent obstacle.

    Args:
        backend: A :class:`~qnm_hw.hardware.neuromorphic.backend.NeuromorphicBackend`, its class
            or a profile.
        n_agents: Agents in the built network.
    """
    b = neuromorphic.load_backend(backend)  # a profile, a class or an instance
    rng = np.random.default_rng(0)
    spec = _conformance_spec(OBS_DIM, 3)
    x = rng.uniform(0.0, 1.0, (n_agents, OBS_DIM)).astype(np.float32)
    ref = _twin_counts(b, spec, x)
    with tempfile.TemporaryDirectory() as tmp:
        round_trip = read_spec(write_spec(spec, Path(tmp) / "net.nir"))
    with b.build(round_trip, n_agents) as runner:
        again = runner.decide(x).spike_counts
    assert np.array_equal(again, ref), "a NIR round trip changed the spike counts"
    with b.build(spec, n_agents) as runner:
        d = runner.decide(x, raster=True)
        assert d.q_values.shape == (n_agents, 9) and d.spike_counts.shape == (n_agents, 9)
        assert d.actions.shape == (n_agents,) and d.actions.dtype == np.int64
        assert np.array_equal(d.actions, np.argmax(d.q_values, axis=1)), "actions = argmax Q"
        assert d.latency_ms > 0
        assert d.hidden_raster is not None and d.hidden_raster.shape[0] == n_agents
        assert d.spike_counts.sum() > 0, "no output spikes: the check would be vacuous"
        equal = np.mean(d.spike_counts == ref)
        assert equal == 1.0, f"spike counts equal to the declared dynamics in only {equal:.3f}"
        # A weight update changes the decisions exactly as a fresh build would.
        flipped = spec.replace(w_out=-spec.w_out, b_out=-spec.b_out + 1.0)
        runner.update_weights(flipped)
        updated = runner.decide(x)
    with b.build(flipped, n_agents) as fresh:
        rebuilt = fresh.decide(x)
    assert np.array_equal(updated.spike_counts, rebuilt.spike_counts), "update_weights differs"
    # The guard silences a move into an adjacent obstacle.
    xp = ACTIONS.index("x+")
    guarded = spec.with_guard(default_guard(OBS_DIM))
    x[:, OBS_LAYOUT["obstacle_proximity"].start] = 0.9
    with b.build(guarded, n_agents) as runner:
        g = runner.decide(x)
    assert not np.any(g.actions == xp) and np.all(g.spike_counts[:, xp] == 0), "guard failed"


def tiny_config(name: str, **tables: Any) -> RunConfig:
    """The demo preset on the tiny forest (12x12x5, 2 agents), short episodes, ``name``."""
    kw = dict(TINY_KWARGS)
    size, n, _ = kw.pop("size"), kw.pop("n_agents"), kw.pop("max_cycles")
    env = {"size": list(size), "n_agents": n, "max_cycles": 8, "options": kw}
    data: dict[str, Any] = {"algo": name, "env": env, "train": {"episodes": 2, "batch_size": 4}}
    return load_config("demo", overrides={**data, **tables})


def _check_act(res: Any, spec: EnvSpec, name: str) -> None:
    actions, probs = np.asarray(res.actions), np.asarray(res.action_probs)
    assert actions.shape == (spec.n_agents,), f"{name}: actions shape {actions.shape}"
    assert np.issubdtype(actions.dtype, np.integer), f"{name}: actions are {actions.dtype}"
    assert ((0 <= actions) & (actions < spec.n_actions)).all(), f"{name}: action out of range"
    assert probs.shape == (spec.n_agents, spec.n_actions), f"{name}: probs shape {probs.shape}"
    assert (probs >= 0).all() and np.allclose(probs.sum(1), 1.0, atol=1e-5), (
        f"{name}: action_probs rows are not distributions"
    )


def _check_steps(algo: Algorithm, env: Any, spec: EnvSpec, name: str, steps: int) -> None:
    """A few explored, learning steps by hand, checking every result."""
    env.reset(seed=0)
    obs = env.observe_all()
    algo.begin_episode(obs, explore=True, episode=0)
    for _ in range(steps):
        state = env.state()
        res = algo.act(obs, explore=True)
        _check_act(res, spec, name)
        next_obs, rewards, costs, term, trunc = env.step_array(res.actions)
        tr = Transition(
            obs,
            state,
            res.actions,
            rewards,
            costs,
            next_obs,
            env.state(),
            term,
            trunc,
            ~(term | trunc),
        )
        losses = algo.observe(tr)
        for key, value in losses.items():
            assert math.isfinite(float(value)), f"{name}: loss {key} = {value}"
        obs = next_obs


def _actions(env: Any, algo: Algorithm, seed: int, explore: bool) -> np.ndarray:
    res = run_episode(env, algo, seed=seed, episode=1, explore=explore, learn=False, record=True)
    return res.trace["actions"]


def check_algorithm(
    algorithm: str | type[Algorithm], *, config: RunConfig | None = None, steps: int = 4
) -> None:
    """Check an algorithm; raises AssertionError naming what broke.

    Args:
        algorithm: A name registered in group ``qnm_hw.algorithms``, or the class itself
            (a plugin's, before it is published).
        config: The run config to build it with (default :func:`tiny_config`).
        steps: Hand-checked steps before the episode-level checks.
    """
    cls = load_algorithm(algorithm) if isinstance(algorithm, str) else algorithm
    name = cls.name
    cfg = config if config is not None else tiny_config(name)
    env = make_env(cfg)
    spec = env_spec(env)
    made: list[Algorithm] = []

    def build() -> Algorithm:
        made.append(cls(cfg, spec))
        return made[-1]

    try:
        first = build()
        _check_steps(first, env, spec, name, steps)
        # A learning episode through the real loop: the cost channel and every column a
        # comparison reads from any algorithm are reported.
        metrics = run_episode(env, first, seed=1, episode=0, explore=True, learn=True).metrics
        for key in ("violations", *EPISODE_COLUMNS):
            assert key in metrics and math.isfinite(metrics[key]), f"{name}: no finite {key}"
        with tempfile.TemporaryDirectory() as tmp:
            rd = RunDirectory(Path(tmp) / "run")
            with rd.locked():
                rd.save_checkpoint("ep-000001", first.checkpoint())
                ckpt = rd.load_checkpoint("ep-000001")
        restored = build()
        restored.restore(ckpt)
        a, b = _actions(env, first, 2, True), _actions(env, restored, 2, True)
        assert np.array_equal(a, b), f"{name}: a restored checkpoint acts differently"
        g1, g2 = _actions(env, build(), 3, False), _actions(env, build(), 3, False)
        assert np.array_equal(g1, g2), f"{name}: greedy actions differ between equal instances"
    finally:
        for algo in made:
            algo.close()
        env.close()
