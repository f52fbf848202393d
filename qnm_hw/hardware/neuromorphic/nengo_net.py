"""Build a :class:`NetworkSpec` as one Nengo network holding every agent (the NIR -> Nengo path).

Three populations addressed through ``.neurons`` (hidden, guard, output) with the spec's weights
as connection transforms. Gains and the threshold are folded into the transforms
(``transform = gain / threshold * W``) and the ensembles get gain 1, so the weights live in
exactly one Nengo signal per connection and a runner can rewrite them in place. Initial voltages
are 0 (see the spec). Used by ``nengo-cpu`` (with a Node feeding the inputs) and by
``loihi-emu`` (without: the inputs enter there as compartment biases).

Two layouts of the same network: per agent (each agent's populations are their own ensembles:
on Loihi an agent's population fits a core), or stacked (each population one ensemble holding
every agent, agent-major, the weights block-diagonal ``nengo.transforms.Sparse``). Nengo's
optimiser merges the neuron updates of same-typed ensembles but not the synapse filters, one per
connection and agent: for 10 agents the per-agent layout runs 141 operators per time step, the
stacked one 21, and a 20-step decision took 10.1 ms instead of 30.0 ms (2.98x at load ~4; 3.9
against 7.5 ms on a quieter machine) with the same spike counts (``python -m bench.neuro_bench``,
"nengo: stacked vs per-agent populations"). The sparse
matrices store every entry of each block, zeros included, so their ``data`` is the dense blocks
in row order (rewritable in place) and each output sums its inputs in the same order as the
dense product.
"""

from __future__ import annotations

import importlib
import warnings
from dataclasses import dataclass, field
from types import ModuleType

import numpy as np
import scipy.sparse

from qnm_hw.hardware.neuromorphic.spec import NetworkSpec


def quiet_import(name: str) -> ModuleType:
    """Import nengo / nengo_loihi without their import-time distutils DeprecationWarning.

    Both call ``distutils.version.LooseVersion`` when imported (setuptools deprecates it); the
    warning is theirs, not ours, and the test suite turns warnings into errors. Only that one
    message is silenced, only during the import.
    """
    with warnings.catch_warnings():
        warnings.filterwarnings(
            "ignore",
            message="distutils Version classes are deprecated",
            category=DeprecationWarning,
        )
        return importlib.import_module(name)


nengo = quiet_import("nengo")


def quiet_build(make):
    """Call ``make()`` (a simulator build) without Nengo's rate diagnostics warnings.

    Nengo computes each ensemble's max rate and intercept from gain and bias for its records;
    gain/bias pairs we set directly (e.g. bias 0) make that diagnostic divide by zero. It does
    not affect the simulation.
    """
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=RuntimeWarning, module="nengo.neurons")
        warnings.filterwarnings("ignore", message="Non-finite values detected in `max_rates`")
        return make()


@dataclass
class AgentObjects:
    """The Nengo objects of ``copies`` consecutive agents (each population agent-major)."""

    hidden: nengo.Ensemble
    output: nengo.Ensemble
    guard: nengo.Ensemble | None
    copies: int = 1
    conns: dict[str, nengo.Connection] = field(default_factory=dict)


def lif_type(spec: NetworkSpec) -> nengo.LIF:
    """Nengo's LIF with the spec's constants and v(0) = 0."""
    return nengo.LIF(
        tau_rc=spec.tau_rc,
        tau_ref=spec.tau_ref,
        min_voltage=spec.min_voltage,
        initial_state={"voltage": nengo.dists.Choice([0.0])},
    )


def transforms(spec: NetworkSpec) -> dict[str, np.ndarray]:
    """Connection transforms and ensemble biases, gains and threshold folded in."""
    eff = spec.effective()
    t = {
        "in_hidden": eff["gain_hidden"][:, None] * spec.w_hidden,
        "c_hidden": (eff["gain_hidden"] * spec.c_hidden)[:, None],
        "hidden_out": eff["gain_out"][:, None] * spec.w_out,
        "c_out": (eff["gain_out"] * spec.c_out)[:, None],
        "bias_hidden": eff["bias_hidden"],
        "bias_out": eff["bias_out"],
    }
    if spec.guard is not None:
        t["in_guard"] = eff["gain_guard"][:, None] * spec.guard.w_in
        t["guard_out"] = eff["gain_out"][:, None] * spec.guard.w_out
        t["bias_guard"] = eff["bias_guard"]
    return t


def block_diagonal(w: np.ndarray, copies: int) -> np.ndarray | nengo.transforms.Sparse:
    """``w`` on the diagonal of a ``copies x copies`` block matrix, as a Nengo transform.

    One copy is the dense ``w`` itself. More are a ``Sparse`` transform whose CSR matrix stores
    every entry of each block (zeros too): its ``data`` is the blocks in row order, so weights
    can be rewritten in place (:func:`block_data`) whatever their zeros.
    """
    if copies == 1:
        return w
    r, c = w.shape
    cols = np.arange(copies)[:, None, None] * c + np.arange(c)[None, None, :]
    indices = np.broadcast_to(cols, (copies, r, c)).reshape(-1)
    indptr = np.arange(copies * r + 1) * c
    shape = (copies * r, copies * c)
    mat = scipy.sparse.csr_matrix((block_data(w, copies), indices, indptr), shape=shape)
    return nengo.transforms.Sparse(shape, init=mat)


def block_data(w: np.ndarray, copies: int) -> np.ndarray:
    """The stored entries of :func:`block_diagonal`'s matrix (every agent has the same ``w``)."""
    return np.tile(np.asarray(w).reshape(-1), copies)


def build_agents(
    spec: NetworkSpec,
    n_agents: int,
    inp: nengo.Node | None,
    one: nengo.Node | None,
    *,
    stacked: bool = False,
) -> list[AgentObjects]:
    """Add ``n_agents`` copies of ``spec`` to the current network.

    Args:
        spec: The network.
        n_agents: Copies.
        inp: Node of size ``n_agents * n_in`` feeding the inputs, or None (inputs as biases).
        one: Node emitting 1, for the synaptic constants ``c`` (None when they are all 0).
        stacked: One ensemble per population holding every agent (one returned group), instead
            of one per agent (``n_agents`` groups).
    """
    per = n_agents if stacked else 1
    tr = transforms(spec)
    return [_add_group(spec, tr, k, per, inp, one) for k in range(0, n_agents, per)]


def _add_group(
    spec: NetworkSpec,
    tr: dict[str, np.ndarray],
    k: int,
    copies: int,
    inp: nengo.Node | None,
    one: nengo.Node | None,
) -> AgentObjects:
    """Agents ``k .. k + copies - 1`` as one group of populations (see :func:`build_agents`).

    ``tr`` holds the spec's :func:`transforms` (computed once for every group).
    """
    syn = nengo.Lowpass(spec.tau_syn)
    lif = lif_type(spec)
    name = f"[{k}]" if copies == 1 else f"[{k}:{k + copies}]"

    def ens(n, bias, label):
        n = n * copies
        bias = np.tile(bias, copies)
        return nengo.Ensemble(n, 1, neuron_type=lif, gain=np.ones(n), bias=bias, label=label + name)

    conns: dict[str, nengo.Connection] = {}

    def connect(key, pre, post, synapse=syn):
        t = tr[key]
        t = np.tile(t, (copies, 1)) if key.startswith("c_") else block_diagonal(t, copies)
        conns[key] = nengo.Connection(pre, post, transform=t, synapse=synapse)

    hidden = ens(spec.n_hidden, tr["bias_hidden"], "hidden")
    output = ens(spec.n_out, tr["bias_out"], "output")
    guard = ens(spec.n_guard, tr["bias_guard"], "guard") if spec.guard is not None else None
    connect("hidden_out", hidden.neurons, output.neurons)
    if guard is not None:
        connect("guard_out", guard.neurons, output.neurons)
    if inp is not None:
        sl = slice(k * spec.n_in, (k + copies) * spec.n_in)
        connect("in_hidden", inp[sl], hidden.neurons)
        if guard is not None:
            connect("in_guard", inp[sl], guard.neurons, synapse=None)  # acts from the first step
    if one is not None:
        connect("c_hidden", one, hidden.neurons)
        connect("c_out", one, output.neurons)
    return AgentObjects(hidden, output, guard, copies, conns)


def has_constants(spec: NetworkSpec) -> bool:
    """Whether the synaptic constants ``c`` are used (foreign NIR Affine biases)."""
    return bool(np.any(spec.c_hidden != 0) or np.any(spec.c_out != 0))
