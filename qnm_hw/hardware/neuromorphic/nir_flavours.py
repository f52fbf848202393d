"""NIR flavours: the one network written for the conventions of the reader that will run it.

NIR 1.0 states continuous-time ODEs; every reader discretises them its own way and reads the
parameters by its own conventions (measured on each reader's own import, docs/nir-readers.md).
A flavour is a graph a named reader executes as the network's declared dynamics, exactly:

* ``standard`` (default; :func:`qnm_hw.hardware.neuromorphic.nir_io.to_graph`): the graph by
  the NIR spec, hidden and guard branches, and the readout as a ``Linear`` node (each action's
  population summed, the value group dropped) before ``Output``, so a graph-only reader's argmax
  over ``Output`` is the policy's decision. Any dynamics; qnm-hw's own reader and
  :mod:`qnm_hw.testing.nir_reader` read it.
* ``neurons``: the same without the readout node (``Output`` = the output layer's neurons, the
  population decoding only in the metadata): the file qnm-hw wrote before the readout node.
* ``norse``, ``snntorch``, ``rockpool``, ``sinabs``: for networks trained with ``--neuro
  nir-portable`` / ``nir-portable-zero``
  (:class:`~qnm_hw.hardware.neuromorphic.dynamics.NIRPortable`): one feed-forward chain
  ``Input -> Affine -> CubaLIF -> Affine -> CubaLIF -> Linear -> Output`` (the guard neurons
  join the hidden layer as neurons with an instantaneous synapse, ``tau_syn = dt``, which is the
  same neuron, since the readers' legacy executors mis-order a side branch), with each reader's
  time and scale conventions folded into the parameters. Sinabs has no CubaLIF: each is written
  as ``LI -> Affine (gain, diagonal) -> LIF``, in a file nir 1.0.4 reads (no ``v_reset``).

Each reader flavour's graph is built from one :class:`Chain` (the network in the portable
dynamics' own units) and read back to it, so qnm-hw reads every flavour it writes. Gains a
reader has no place for fold into the weights (read back as gain 1: the same network).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import nir
import numpy as np

from qnm_hw.core.errors import UserError

#: Dynamics whose networks the reader flavours write (the readers' integration).
PORTABLE_DYNAMICS = ("nir-portable", "nir-portable-zero")
#: Rockpool's synapse multiplies its input by exp(-dt/tau_syn): an instantaneous synapse is
#: written as this decay (e^-40, below float32's resolution of the current it carries).
_INSTANT_DECAY = float(np.exp(-40.0))
#: snnTorch 1.0's importer integrates at this dt whatever the graph says.
SNNTORCH_DT = 1e-4


@dataclass
class Chain:
    """The network as one feed-forward chain, in :class:`NIRPortable`'s units (threshold 1).

    Layer 1 is the hidden layer with the guard neurons after it (``ki1 = 1`` for them). Per
    step: ``I1 += ki1 (w1 x + c1 - I1)``, ``v1 += kv (g1 I1 - v1)``; ``I2 += ki (w2 s1 / dt + c2 -
    I2)``, ``v2 += kv (g2 I2 - v2)``; the decision is ``argmax readout @ counts2``.
    """

    w1: np.ndarray
    c1: np.ndarray
    g1: np.ndarray
    ki1: np.ndarray
    w2: np.ndarray
    c2: np.ndarray
    g2: np.ndarray
    readout: np.ndarray
    kv: float
    ki: float
    dt: float


def readout_matrix(n_actions: int, population: int, n_out: int) -> np.ndarray:
    """``[n_actions, n_out]``: row ``a`` sums action ``a``'s population; the value group drops."""
    r = np.zeros((n_actions, n_out), dtype=np.float32)
    for a in range(n_actions):
        r[a, a * population : (a + 1) * population] = 1.0
    return r


def chain_of(spec: Any) -> Chain:
    """The :class:`Chain` of a ``nir-portable`` spec (validated by the caller)."""
    e = {k: np.asarray(v, dtype=np.float64) for k, v in spec.effective().items()}
    f = lambda a: np.asarray(a, dtype=np.float64)  # noqa: E731
    dt, kv, ki = float(spec.dt), spec.dt / spec.tau_rc, spec.dt / spec.tau_syn
    w1, c1 = f(spec.w_hidden), f(spec.c_hidden) + e["bias_hidden"] / e["gain_hidden"]
    g1, ki1 = e["gain_hidden"], np.full(spec.n_hidden, ki)
    w2 = f(spec.w_out)
    if spec.guard is not None:
        g = spec.guard
        w1 = np.vstack([w1, f(g.w_in)])
        c1 = np.concatenate([c1, e["bias_guard"] / e["gain_guard"]])
        g1 = np.concatenate([g1, e["gain_guard"]])
        ki1 = np.concatenate([ki1, np.ones(g.n_guard)])
        w2 = np.hstack([w2, f(g.w_out)])
    return Chain(
        w1=w1,
        c1=c1,
        g1=g1,
        ki1=ki1,
        w2=w2,
        c2=f(spec.c_out) + e["bias_out"] / e["gain_out"],
        g2=e["gain_out"],
        readout=readout_matrix(spec.n_actions, spec.population, spec.n_out),
        kv=kv,
        ki=ki,
        dt=dt,
    )


def _f32(a: Any) -> np.ndarray:
    return np.asarray(a, dtype=np.float32)


def _full(n: int, v: float) -> np.ndarray:
    return np.full(n, v, dtype=np.float32)


def _cuba(tau_syn, tau_mem, r, w_in=1.0, v_th=1.0) -> nir.CubaLIF:
    n = len(tau_syn)
    return nir.CubaLIF(
        tau_syn=_f32(tau_syn),
        tau_mem=_f32(np.broadcast_to(tau_mem, n)),
        r=_f32(np.broadcast_to(r, n)),
        v_leak=_full(n, 0.0),
        v_threshold=_f32(np.broadcast_to(v_th, n)),
        v_reset=_full(n, 0.0),
        w_in=_f32(np.broadcast_to(w_in, n)),
    )


def _graph(c: Chain, layers: dict[str, nir.NIRNode], readout: nir.NIRNode) -> nir.NIRGraph:
    """``Input -> layers... -> readout -> Output``, edges in that order."""
    nodes = {
        "input": nir.Input(input_type={"input": np.array([c.w1.shape[1]])}),
        **layers,
        "readout": readout,
        "output": nir.Output(output_type={"output": np.array([c.readout.shape[0]])}),
    }
    names = list(nodes)
    return nir.NIRGraph(nodes=nodes, edges=list(zip(names[:-1], names[1:], strict=False)))


# ------------------------------------------------------------------------ the reader flavours
def _norse(c: Chain) -> nir.NIRGraph:
    """Norse 1.1's flavour (``norse.torch.from_nir(graph, dt=dt)``).

    Forward Euler, current first, spikes of amplitude 1 (so the weights after a spiking layer
    carry ``1 / dt``), both states starting at ``v_leak`` (0 here), reset by the reader's
    ``reset_method`` (``reset_value`` to 0 is the network's for ``nir-portable-zero``).
    """
    layers = {
        "l1_affine": nir.Affine(weight=_f32(c.w1), bias=_f32(c.c1)),
        "l1": _cuba(c.dt / c.ki1, c.dt / c.kv, c.g1),
        "l2_affine": nir.Affine(weight=_f32(c.w2 / c.dt), bias=_f32(c.c2)),
        "l2": _cuba(np.full(len(c.c2), c.dt / c.ki), c.dt / c.kv, c.g2),
    }
    return _graph(c, layers, nir.Linear(weight=_f32(c.readout)))


def _norse_back(g: nir.NIRGraph, c: Chain) -> None:
    n = g.nodes
    c.w1, c.c1, c.g1 = _w(n["l1_affine"]), _b(n["l1_affine"]), _v(n["l1"].r)
    c.w2, c.c2, c.g2 = _w(n["l2_affine"]) * c.dt, _b(n["l2_affine"]), _v(n["l2"].r)


def _snntorch(c: Chain) -> nir.NIRGraph:
    """The snnTorch 1.0 flavour (``snntorch.import_nir.import_from_nir(graph)``).

    Synaptic at a hard-coded dt of 1e-4 (``alpha = 1 - 1e-4 / tau_syn``, ``beta = 1 - 1e-4 /
    tau_mem``; it requires ``r = tau_mem / 1e-4`` and ``v_leak = 0``), ``syn = alpha syn + in``,
    ``mem = beta mem + syn``, threshold ``v_threshold / (w_in 1e-4 / tau_syn)``, reset to 0,
    spikes of amplitude 1. The time constants are written so its decays are the network's;
    gains fold into the weights.
    """
    s1, s2 = c.kv * c.g1 * c.ki1, c.kv * c.g2 * c.ki
    tau_mem = SNNTORCH_DT / c.kv

    def layer(ki: np.ndarray) -> nir.CubaLIF:
        # Its threshold is v_threshold / (w_in * 1e-4 / tau_syn), one value per layer: written
        # as that very float32 quotient's denominator, so the threshold is exactly 1.
        tau_syn = _f32(SNNTORCH_DT / ki)
        return _cuba(tau_syn, tau_mem, tau_mem / SNNTORCH_DT, v_th=SNNTORCH_DT / tau_syn)

    layers = {
        "l1_affine": nir.Affine(weight=_f32(c.w1 * s1[:, None]), bias=_f32(c.c1 * s1)),
        "l1": layer(c.ki1),
        "l2_affine": nir.Affine(weight=_f32(c.w2 * s2[:, None] / c.dt), bias=_f32(c.c2 * s2)),
        "l2": layer(np.full(len(c.c2), c.ki)),
    }
    return _graph(c, layers, nir.Linear(weight=_f32(c.readout)))


def _snntorch_back(g: nir.NIRGraph, c: Chain) -> None:
    n = g.nodes
    s1 = c.kv * c.ki1
    c.w1, c.c1 = _w(n["l1_affine"]) / s1[:, None], _b(n["l1_affine"]) / s1
    c.g1 = np.ones(len(c.c1))
    s2 = c.kv * c.ki
    c.w2, c.c2 = _w(n["l2_affine"]) * c.dt / s2, _b(n["l2_affine"]) / s2
    c.g2 = np.ones(len(c.c2))


def _rockpool_decay(ki: np.ndarray) -> np.ndarray:
    return np.where(ki < 1.0, 1.0 - np.minimum(ki, 1.0), _INSTANT_DECAY)


def _rockpool(c: Chain) -> nir.NIRGraph:
    """Rockpool 3.1's flavour (``rockpool.nn.modules.torch.nir.from_nir(graph)``).

    CubaLIF -> LIFTorch at ``dt = tau_mem / (1 + r)``, exponential decays (``isyn =
    exp(-dt/tau_syn) (isyn + in)``, ``vmem = exp(-dt/tau_mem) vmem + isyn + v_leak``),
    subtractive reset of ``floor(v/th)`` spikes of amplitude 1; ``w_in`` and the rest of ``r``
    ignored. Time constants are written so its decays are the network's Euler factors; gains
    fold into the weights.
    """
    b1, b2 = _rockpool_decay(c.ki1), _rockpool_decay(np.array([c.ki]))[0]
    s1, s2 = c.kv * c.g1 * c.ki1 / b1, c.kv * c.g2 * c.ki / b2
    tau_mem = -c.dt / np.log(1.0 - c.kv)
    r = tau_mem / c.dt - 1.0
    layers = {
        "l1_affine": nir.Affine(weight=_f32(c.w1 * s1[:, None]), bias=_f32(c.c1 * s1)),
        "l1": _cuba(-c.dt / np.log(b1), tau_mem, r),
        "l2_affine": nir.Affine(weight=_f32(c.w2 * s2[:, None] / c.dt), bias=_f32(c.c2 * s2)),
        "l2": _cuba(np.full(len(c.c2), -c.dt / np.log(b2)), tau_mem, r),
    }
    return _graph(c, layers, nir.Linear(weight=_f32(c.readout)))


def _rockpool_back(g: nir.NIRGraph, c: Chain) -> None:
    n = g.nodes
    s1 = c.kv * c.ki1 / _rockpool_decay(c.ki1)
    s2 = c.kv * c.ki / _rockpool_decay(np.array([c.ki]))[0]
    c.w1, c.c1 = _w(n["l1_affine"]) / s1[:, None], _b(n["l1_affine"]) / s1
    c.w2, c.c2 = _w(n["l2_affine"]) * c.dt / s2, _b(n["l2_affine"]) / s2
    c.g1, c.g2 = np.ones(len(c.c1)), np.ones(len(c.c2))


def _sinabs_li(ki: np.ndarray) -> np.ndarray:
    # Sinabs' time constants are in steps: exp(-1 / tau) = 1 - ki; an instantaneous synapse
    # (ki = 1) decays by exp(-1000) = 0 in float32.
    safe = np.clip(1.0 - ki, 1e-30, 1.0)
    return np.where(ki < 1.0, -1.0 / np.log(safe), 1e-3)


def _sinabs(c: Chain) -> nir.NIRGraph:
    """Sinabs 3.1's flavour (``sinabs.nir.from_nir(graph, batch_size=B)``; nir <= 1.0.4).

    Sinabs has no CubaLIF: each is ``LI -> Affine -> LIF`` (LI: ``v = exp(-1/tau) v + in``;
    LIF: the same plus ``trunc(v/th)`` spikes and subtractive reset; time constants in steps,
    ``v_leak = 0``, ``r = 1``, spikes of amplitude 1), the gain in the middle Affine's
    diagonal; Affine everywhere (its importer has no Linear).
    """
    n1, n2 = len(c.c1), len(c.c2)
    tau_lif = -1.0 / np.log(1.0 - c.kv)

    def li(ki: np.ndarray) -> nir.LI:
        n = len(ki)
        return nir.LI(tau=_f32(_sinabs_li(ki)), r=_full(n, 1.0), v_leak=_full(n, 0.0))

    def lif(n: int) -> nir.LIF:
        ones, zeros = _full(n, 1.0), _full(n, 0.0)
        return nir.LIF(tau=_full(n, tau_lif), r=ones, v_leak=zeros, v_threshold=ones)

    layers = {
        "l1_affine": nir.Affine(weight=_f32(c.w1 * c.ki1[:, None]), bias=_f32(c.c1 * c.ki1)),
        "l1_syn": li(c.ki1),
        "l1_gain": nir.Affine(weight=_f32(np.diag(c.kv * c.g1)), bias=_full(n1, 0.0)),
        "l1": lif(n1),
        "l2_affine": nir.Affine(weight=_f32(c.w2 * c.ki / c.dt), bias=_f32(c.c2 * c.ki)),
        "l2_syn": li(np.full(n2, c.ki)),
        "l2_gain": nir.Affine(weight=_f32(np.diag(c.kv * c.g2)), bias=_full(n2, 0.0)),
        "l2": lif(n2),
    }
    readout = nir.Affine(weight=_f32(c.readout), bias=_full(c.readout.shape[0], 0.0))
    return _graph(c, layers, readout)


def _sinabs_back(g: nir.NIRGraph, c: Chain) -> None:
    n = g.nodes
    c.w1, c.c1 = _w(n["l1_affine"]) / c.ki1[:, None], _b(n["l1_affine"]) / c.ki1
    c.g1 = np.diag(_w(n["l1_gain"])) / c.kv
    c.w2, c.c2 = _w(n["l2_affine"]) * c.dt / c.ki, _b(n["l2_affine"]) / c.ki
    c.g2 = np.diag(_w(n["l2_gain"])) / c.kv


def _w(node: Any) -> np.ndarray:
    return np.asarray(node.weight, dtype=np.float64)


def _b(node: Any) -> np.ndarray:
    return np.asarray(node.bias, dtype=np.float64)


def _v(a: Any) -> np.ndarray:
    return np.asarray(a, dtype=np.float64)


# --------------------------------------------------------------------------------- registry
@dataclass(frozen=True)
class Flavour:
    """One flavour: who reads it, how to run it, which dynamics it carries exactly.

    ``build``/``back`` are None for the flavours :mod:`nir_io` writes itself (standard,
    neurons); ``nir_1_0_4``: the file must load in nir 1.0.4 (no ``v_reset``).
    """

    name: str
    library: str
    reader: str
    run: str
    dynamics: tuple[str, ...] | None  # None: any dynamics
    build: Callable[[Chain], nir.NIRGraph] | None = None
    back: Callable[[nir.NIRGraph, Chain], None] | None = None
    nir_1_0_4: bool = False


_RUN = "feed the observation (input vector) for `steps` steps; the decision is the argmax of "
FLAVOURS: dict[str, Flavour] = {
    f.name: f
    for f in (
        Flavour(
            "standard",
            "NIR",
            "any NIR reader (qnm-hw's own; qnm_hw.testing.nir_reader)",
            _RUN + "Output's spike counts over the window",
            None,
        ),
        Flavour(
            "neurons",
            "qnm-hw",
            "qnm-hw before the readout node (Output = the output layer's neurons)",
            "decode the Output counts by the metadata's population/value_group",
            None,
        ),
        Flavour(
            "norse",
            "Norse 1.1.0",
            "Norse 1.1.0: norse.torch.from_nir(graph, dt=dt, reset_method=reset_value for "
            "nir-portable-zero / reset_subtract for nir-portable)",
            _RUN + "the summed outputs (call the module step by step, passing its state back)",
            PORTABLE_DYNAMICS,
            _norse,
            _norse_back,
        ),
        Flavour(
            "snntorch",
            "snnTorch 1.0.0",
            "snnTorch 1.0.0: snntorch.import_nir.import_from_nir(graph) (resets to 0)",
            _RUN + "the summed outputs (reset the hidden states first: snntorch.utils.reset)",
            PORTABLE_DYNAMICS,
            _snntorch,
            _snntorch_back,
        ),
        Flavour(
            "rockpool",
            "Rockpool 3.1.0",
            "Rockpool 3.1.0: rockpool.nn.modules.torch.nir.from_nir(graph) (subtractive reset)",
            _RUN + "the outputs summed over time (one call on [batch, steps, inputs])",
            PORTABLE_DYNAMICS,
            _rockpool,
            _rockpool_back,
        ),
        Flavour(
            "sinabs",
            "Sinabs 3.1.3",
            "Sinabs 3.1.3 (nir 1.0.4): sinabs.nir.from_nir(graph, batch_size=B) "
            "(subtractive reset)",
            _RUN + "the outputs summed over time (one call on [batch * steps, inputs])",
            PORTABLE_DYNAMICS,
            _sinabs,
            _sinabs_back,
            nir_1_0_4=True,
        ),
    )
}
DEFAULT_FLAVOUR = "standard"


def flavour(name: str, dynamics: str | None = None) -> Flavour:
    """The flavour ``name``; with ``dynamics``, checked to carry them exactly.

    Raises:
        UserError: unknown name, or a reader flavour for a network of other dynamics.
    """
    if name not in FLAVOURS:
        raise UserError(f"unknown NIR flavour {name!r}; choose one of: {', '.join(FLAVOURS)}")
    f = FLAVOURS[name]
    if dynamics is not None and f.dynamics is not None and dynamics not in f.dynamics:
        raise UserError(
            f"--flavour {name} writes the network for {f.library}'s integration, "
            f"which executes networks trained with --neuro {' or '.join(f.dynamics)}; this one "
            f"was trained for {dynamics!r}: export it --flavour standard, or train with "
            "--neuro nir-portable"
        )
    return f
