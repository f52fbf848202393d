"""The planner's circuits: one description, compiled to a Qiskit template and to the engine.

Each ansatz is a sequence of *layers* over ``n`` qubits, every gate carrying its own angle
(``a[k]``, one :class:`~qiskit.circuit.ParameterVector` entry per gate), so that the two-term
parameter-shift rule applies to each angle exactly. The trainable parameters ``theta`` (24 per
agent for both ansätze at n = 6, p = 2) map *linearly* to the gate angles through an
observation-dependent matrix: ``angles = J(o) @ theta`` (:meth:`Ansatz.jacobian`), so
``dE/dtheta = J(o)^T dE/da`` (chain rule) from the angle gradients.

QAOA (``qaoa_ansatz``), per the paper: ``|+>^n`` then for ``l = 1..p``
``exp(-i B_l) exp(-i C_l)`` with

* cost layer ``exp(-i sum_k gamma_{l,k} c_k(o) P_k)``, where ``P_k`` runs over the ``n`` terms
  ``Z_i`` and the ``n - 1`` nearest-neighbour terms ``Z_i Z_{i+1}`` and ``c_k(o)`` are the
  coefficients of the *least-squares projection* of the standardised plan cost onto those
  terms (Walsh-Hadamard coefficients: the Walsh functions are orthogonal, so the projection is
  ``c_k = mean_z C(z) P_k(z)``). This projection is what "linear nearest-neighbour entanglement"
  means here: the circuit implements ``exp(-i gamma C_proj)`` exactly, with RZ and RZZ gates on a
  line; higher-order Walsh terms of C are dropped. Exact scoring (rewards, the mask, the prior)
  still uses the full diagonal C; the simulators simulate the same circuit, so the two paths
  agree. ``gamma_{l,k}`` is one trainable weight per term and layer (multi-angle QAOA,
  initialised equal across terms, i.e. standard QAOA).
* mixer layer ``exp(-i beta_l sum_i X_i)``: ``RX(2 beta_l)`` on every qubit.

Parameters per agent: ``theta = [gamma_{1,0..2n-2}, beta_1, gamma_{2,...}, beta_2]``,
``(2n - 1 + 1) * p = 24`` for n = 6, p = 2.

VQC (``vqc_ansatz``), the paper's alternative ``pi(a|h) = |<a|U(theta, h)|0>|^2`` with data
re-uploading: ``L`` layers of ``RY(w_{l,q} x_q(h) + b_{l,q})`` on every qubit followed by a CZ
chain, ``theta = [w_1, b_1, w_2, b_2]`` (24 for n = 6, L = 2); the features ``x_q`` are the linear
Walsh coefficients of the standardised cost (a plan-aligned summary of the observation).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cache, cached_property

import numpy as np
from qiskit import QuantumCircuit
from qiskit.circuit import ParameterVector

from qnm_hw.core.errors import ValidationError


@cache
def z_signs(n: int) -> np.ndarray:
    """``s[q, z] = +1`` if bit ``q`` of ``z`` is 0 else -1 (the eigenvalue of ``Z_q``)."""
    z = np.arange(2**n)
    out = 1.0 - 2.0 * ((z[None, :] >> np.arange(n)[:, None]) & 1)
    out.setflags(write=False)
    return out


def cost_terms(n: int) -> tuple[tuple[int, ...], ...]:
    """The Pauli-Z terms of the cost layer: ``(i,)`` for i < n, then ``(i, i+1)``."""
    return tuple((i,) for i in range(n)) + tuple((i, i + 1) for i in range(n - 1))


@cache
def term_signs(n: int) -> np.ndarray:
    """Walsh functions of :func:`cost_terms`: ``[n_terms, 2^n]`` of +-1."""
    s = z_signs(n)
    out = np.stack([np.prod(s[list(t)], axis=0) for t in cost_terms(n)])
    out.setflags(write=False)
    return out


def project_cost(costs: np.ndarray, n: int) -> np.ndarray:
    """Standardise each row of ``costs`` and project it onto the Z / nearest-neighbour ZZ terms.

    Args:
        costs: ``[batch, 2^n]`` diagonal costs.
        n: Number of qubits.

    Returns:
        ``[batch, 2n - 1]`` coefficients ``c_k`` such that ``sum_k c_k P_k(z)`` is the
        least-squares approximation of the standardised cost (constant term dropped: it is a
        global phase).
    """
    c = np.asarray(costs, dtype=np.float64)
    std = c.std(axis=1, keepdims=True)
    cn = (c - c.mean(axis=1, keepdims=True)) / np.where(std > 1e-9, std, 1.0)
    return cn @ term_signs(n).T / 2**n


@dataclass(frozen=True)
class Layer:
    """One layer of an ansatz.

    Attributes:
        kind: ``"plus"`` (prepare ``|+>^n``), ``"zphase"`` (``exp(-i/2 sum_k a_k P_k)``: RZ / RZZ
            gates), ``"rx"`` / ``"ry"`` (one rotation per qubit), ``"cz_chain"`` (fixed).
        angles: Indices of the angles used, in gate order.
        terms: For ``zphase``, the Z-support of each gate.
    """

    kind: str
    angles: tuple[int, ...] = ()
    terms: tuple[tuple[int, ...], ...] = ()


@dataclass(frozen=True)
class Ansatz:
    """A planner circuit family: gate layers plus the linear map from theta to gate angles.

    Attributes:
        name: ``"qaoa"`` or ``"vqc"``.
        num_qubits: Qubits (6 for the planner).
        layers: The gate layers.
        num_angles: Gate angles (circuit parameters).
        num_params: Trainable parameters per agent.
        jac_terms: For each angle, the list of ``(param index, feature index or -1, scale)``
            such that ``angle = sum scale * feature * theta[param]`` (feature -1 means 1).
        num_features: Width of the per-agent feature vector.
    """

    name: str
    num_qubits: int
    layers: tuple[Layer, ...]
    num_angles: int
    num_params: int
    jac_terms: tuple[tuple[tuple[int, int, float], ...], ...]
    num_features: int
    init: tuple[float, ...] = field(default=())

    @cached_property
    def template(self) -> QuantumCircuit:
        """The parameterised circuit (no measurements); angles ``a[0..num_angles-1]``."""
        a = ParameterVector("a", self.num_angles)
        qc = QuantumCircuit(self.num_qubits, name=f"{self.name}_planner")
        n = self.num_qubits
        for layer in self.layers:
            if layer.kind == "plus":
                qc.h(range(n))
            elif layer.kind == "zphase":
                for k, t in zip(layer.angles, layer.terms, strict=True):
                    if len(t) == 1:
                        qc.rz(a[k], t[0])
                    else:
                        qc.rzz(a[k], t[0], t[1])
            elif layer.kind == "rx":
                for q, k in enumerate(layer.angles):
                    qc.rx(a[k], q)
            elif layer.kind == "ry":
                for q, k in enumerate(layer.angles):
                    qc.ry(a[k], q)
            elif layer.kind == "cz_chain":
                for q in range(n - 1):
                    qc.cz(q, q + 1)
            else:  # pragma: no cover - layers are built in this module only
                raise AssertionError(layer.kind)
        return qc

    @cached_property
    def _jac_index(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        rows, params, feats, scales = [], [], [], []
        for k, terms in enumerate(self.jac_terms):
            for p, f, s in terms:
                rows.append(k)
                params.append(p)
                feats.append(f)
                scales.append(s)
        return np.array(rows), np.array(params), np.array(feats), np.array(scales, dtype=float)

    def jacobian(self, features: np.ndarray) -> np.ndarray:
        """``J[b, k, p] = d angle_k / d theta_p`` for each agent's features ``[batch, F]``."""
        f = np.asarray(features, dtype=np.float64)
        if f.ndim != 2 or f.shape[1] != self.num_features:
            raise ValidationError(
                f"{self.name} features must have shape [batch, {self.num_features}], "
                f"got {list(f.shape)}"
            )
        rows, params, feats, scales = self._jac_index
        fx = np.concatenate([f, np.ones((f.shape[0], 1))], axis=1)  # index -1 -> ones column
        jac = np.zeros((f.shape[0], self.num_angles, self.num_params))
        np.add.at(jac, (slice(None), rows, params), fx[:, feats] * scales)
        return jac

    def angles(self, theta: np.ndarray, features: np.ndarray) -> np.ndarray:
        """Gate angles ``[batch, num_angles]`` for parameters ``[batch, P]`` and features."""
        return np.einsum("bkp,bp->bk", self.jacobian(features), np.asarray(theta, dtype=float))


def qaoa_ansatz(n: int = 6, p: int = 2) -> Ansatz:
    """QAOA with per-term cost weights (see module docstring); features = cost coefficients."""
    terms = cost_terms(n)
    nt = len(terms)
    layers: list[Layer] = [Layer("plus")]
    jac: list[tuple[tuple[int, int, float], ...]] = []
    init: list[float] = []
    k = 0
    for layer in range(p):
        base = layer * (nt + 1)
        # gamma_{l,t} * c_t(o) with RZ(phi) = exp(-i phi Z / 2): phi = 2 gamma c.
        layers.append(Layer("zphase", tuple(range(k, k + nt)), terms))
        jac += [((base + t, t, 2.0),) for t in range(nt)]
        k += nt
        layers.append(Layer("rx", tuple(range(k, k + n))))
        jac += [((base + nt, -1, 2.0),)] * n
        k += n
        # Linear-ramp initialisation (gamma grows, beta shrinks across layers).
        frac = (layer + 0.5) / p
        init += [0.8 * frac] * nt + [0.6 * (1.0 - frac)]
    return Ansatz("qaoa", n, tuple(layers), k, p * (nt + 1), tuple(jac), nt, tuple(init))


def vqc_ansatz(n: int = 6, n_layers: int = 2) -> Ansatz:
    """Data re-uploading VQC: ``RY(w x + b)`` per qubit then a CZ chain, ``n_layers`` times."""
    layers: list[Layer] = []
    jac: list[tuple[tuple[int, int, float], ...]] = []
    init: list[float] = []
    for layer in range(n_layers):
        k0 = layer * n
        base = layer * 2 * n
        layers.append(Layer("ry", tuple(range(k0, k0 + n))))
        layers.append(Layer("cz_chain"))
        jac += [((base + q, q, 1.0), (base + n + q, -1, 1.0)) for q in range(n)]
        # b = pi/2 on the first layer starts near |+>^n; the feature weights tilt it.
        init += [0.5] * n + ([np.pi / 2] if layer == 0 else [0.0]) * n
    # The features are the linear Walsh coefficients (first n of project_cost's output).
    return Ansatz(
        "vqc", n, tuple(layers), n * n_layers, 2 * n * n_layers, tuple(jac), n, tuple(init)
    )


def ansatz_features(ansatz: Ansatz, costs: np.ndarray) -> np.ndarray:
    """Per-agent features of ``ansatz`` from the diagonal costs ``[batch, 2^n]``."""
    coeff = project_cost(costs, ansatz.num_qubits)
    return coeff[:, : ansatz.num_features]
