"""Exact batched statevector engine for the planner ansätze, in numpy and in torch (autograd).

Every layer of an :class:`~qnm_hw.hardware.quantum.ansatz.Ansatz` is a diagonal phase between fixed
unitaries: RZ / RZZ gates are diagonal, ``RX(a)`` on all qubits is ``H^n diag H^n`` and ``RY`` is
``S^n H^n diag H^n S^dagger^n``. The engine therefore computes *all* phase exponents of a batch
with one matrix product (``angles [B, K] @ G [K, blocks * 2^n]``), one ``exp``, and per block
one elementwise product and one ``[B, 2^n] @ [2^n, 2^n]`` product with consecutive fixed
unitaries merged. For 6 qubits that is about a dozen array operations per batch, whatever the
batch size, in complex128: the practical limit of a batched simulator, and differentiable in
torch. Tests check it against Aer's statevector to 1e-9.

Row-vector convention: a state is a row ``psi [B, 2^n]`` and a fixed step is ``psi @ R``.
"""

from __future__ import annotations

from functools import cached_property

import numpy as np
import torch

from qnm_hw.core.errors import ValidationError
from qnm_hw.hardware.quantum.ansatz import Ansatz, z_signs


def hadamard_n(n: int) -> np.ndarray:
    """``H^{(x) n}`` as a real ``[2^n, 2^n]`` matrix (symmetric)."""
    z = np.arange(2**n)
    pop = np.vectorize(lambda v: bin(v).count("1"))(z[:, None] & z[None, :])
    return (1.0 - 2.0 * (pop & 1)) / np.sqrt(2**n)


def _popcount(n: int) -> np.ndarray:
    z = np.arange(2**n)
    return ((z[:, None] >> np.arange(n)[None, :]) & 1).sum(axis=1)


class BatchedStatevector:
    """Outcome probabilities of an ansatz for a batch of angle vectors, in one pass.

    Args:
        ansatz: The circuit family; its layers fix the program.
    """

    def __init__(self, ansatz: Ansatz) -> None:
        self.ansatz = ansatz
        n = ansatz.num_qubits
        dim = 2**n
        hn = hadamard_n(n)
        s_phase = (1j) ** _popcount(n)  # S^n is diagonal: i^{popcount(z)}
        zs = z_signs(n)
        blocks: list[np.ndarray] = []  # generator rows per block: G_b [K, dim]
        after: list[np.ndarray | None] = []  # fixed matrix applied after each block
        pending = np.eye(dim, dtype=complex)  # fixed unitary accumulated before the next block
        v0 = np.zeros(dim, dtype=complex)
        v0[0] = 1.0

        def flush_into_state_or_block() -> None:
            nonlocal pending, v0
            if np.allclose(pending, np.eye(dim)):
                return
            if not blocks:
                v0 = v0 @ pending
            else:
                prev = after[-1]
                after[-1] = pending if prev is None else prev @ pending
            pending = np.eye(dim, dtype=complex)

        for layer in ansatz.layers:
            if layer.kind == "plus":
                pending = pending @ hn
            elif layer.kind == "cz_chain":
                bits = (np.arange(dim)[:, None] >> np.arange(n)[None, :]) & 1
                sign = 1.0 - 2.0 * ((bits[:, :-1] * bits[:, 1:]).sum(axis=1) & 1)
                pending = pending @ np.diag(sign.astype(complex))
            else:
                g = np.zeros((ansatz.num_angles, dim))
                if layer.kind == "zphase":
                    for k, t in zip(layer.angles, layer.terms, strict=True):
                        g[k] = 0.5 * np.prod(zs[list(t)], axis=0)
                    pre, post = None, None
                elif layer.kind == "rx":
                    for q, k in enumerate(layer.angles):
                        g[k] = 0.5 * zs[q]
                    pre, post = hn, hn
                elif layer.kind == "ry":
                    for q, k in enumerate(layer.angles):
                        g[k] = 0.5 * zs[q]
                    pre = np.diag(s_phase.conj()) @ hn
                    post = hn @ np.diag(s_phase)
                else:  # pragma: no cover
                    raise AssertionError(layer.kind)
                if pre is not None:
                    pending = pending @ pre
                flush_into_state_or_block()
                blocks.append(g)
                after.append(None)
                if post is not None:
                    pending = pending @ post
        flush_into_state_or_block()
        self._v0 = v0
        self._g = np.concatenate(blocks, axis=1)  # [K, n_blocks * dim]
        self._after = after
        self._dim = dim
        self._nblocks = len(blocks)

    def _check(self, angles: object) -> np.ndarray:
        a = np.asarray(angles, dtype=np.float64)
        if a.ndim != 2 or a.shape[1] != self.ansatz.num_angles:
            raise ValidationError(
                f"angles must have shape [batch, {self.ansatz.num_angles}], got {list(a.shape)}"
            )
        return a

    def statevector(self, angles: np.ndarray) -> np.ndarray:
        """Final states ``[B, 2^n]`` (complex128) for angles ``[B, K]``."""
        a = self._check(angles)
        phases = np.exp(-1j * (a @ self._g)).reshape(a.shape[0], self._nblocks, self._dim)
        psi = np.broadcast_to(self._v0, (a.shape[0], self._dim))
        for b in range(self._nblocks):
            psi = psi * phases[:, b]
            mat = self._after[b]
            if mat is not None:
                psi = psi @ mat
        return psi

    def probabilities(self, angles: np.ndarray) -> np.ndarray:
        """Exact outcome probabilities ``[B, 2^n]`` (float64), Qiskit bit order."""
        psi = self.statevector(angles)
        return psi.real**2 + psi.imag**2

    @cached_property
    def _torch_consts(self) -> tuple[torch.Tensor, torch.Tensor, list[torch.Tensor | None]]:
        v0 = torch.from_numpy(self._v0)
        g = torch.from_numpy(self._g)
        after = [
            None if m is None else torch.from_numpy(np.ascontiguousarray(m)) for m in self._after
        ]
        return v0, g, after

    def probabilities_torch(self, angles: torch.Tensor) -> torch.Tensor:
        """Differentiable probabilities ``[B, 2^n]`` (float64) for angles ``[B, K]`` (float64)."""
        if angles.ndim != 2 or angles.shape[1] != self.ansatz.num_angles:
            raise ValidationError(
                f"angles must have shape [batch, {self.ansatz.num_angles}], "
                f"got {list(angles.shape)}"
            )
        v0, g, after = self._torch_consts
        expo = (angles.to(torch.float64) @ g).reshape(angles.shape[0], self._nblocks, self._dim)
        phases = torch.polar(torch.ones_like(expo), -expo)
        psi = v0.expand(angles.shape[0], self._dim)
        for b in range(self._nblocks):
            psi = psi * phases[:, b]
            mat = after[b]
            if mat is not None:
                psi = psi @ mat
        return psi.real**2 + psi.imag**2
