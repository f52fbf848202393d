"""Build a :class:`NetworkSpec` as one Nengo network holding every agent (the NIR -> Nengo path).

Each agent is three ensembles addressed through ``.neurons`` (hidden, guard, output) with the
spec's weights as connection transforms. Gains and the threshold are folded into the
transforms (``transform = gain / threshold * W``) and the ensembles get gain 1, so the weights live
in exactly one Nengo signal per connection and :func:`set_weights` can rewrite them in place.
Initial voltages are 0 (see the spec). Used by ``nengo-cpu`` (with a Node feeding the inputs) and
by ``loihi-emu`` (without: the inputs enter there as compartment biases).
"""

from __future__ import annotations

import importlib
import warnings
from dataclasses import dataclass, field
from types import ModuleType

import numpy as np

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
    """The Nengo objects of one agent."""

    hidden: nengo.Ensemble
    output: nengo.Ensemble
    guard: nengo.Ensemble | None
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


def build_agents(
    spec: NetworkSpec, n_agents: int, inp: nengo.Node | None, one: nengo.Node | None
) -> list[AgentObjects]:
    """Add ``n_agents`` copies of ``spec`` to the current network.

    Args:
        spec: The network.
        n_agents: Copies.
        inp: Node of size ``n_agents * n_in`` feeding the inputs, or None (inputs as biases).
        one: Node emitting 1, for the synaptic constants ``c`` (None when they are all 0).
    """
    tr = transforms(spec)
    syn = nengo.Lowpass(spec.tau_syn)
    agents = []
    for k in range(n_agents):
        lif = lif_type(spec)

        def ens(n, bias, label, lif=lif, k=k):
            return nengo.Ensemble(
                n, 1, neuron_type=lif, gain=np.ones(n), bias=bias, label=f"{label}[{k}]"
            )

        hidden = ens(spec.n_hidden, tr["bias_hidden"], "hidden")
        output = ens(spec.n_out, tr["bias_out"], "output")
        guard = ens(spec.n_guard, tr["bias_guard"], "guard") if spec.guard is not None else None
        a = AgentObjects(hidden, output, guard)
        a.conns["hidden_out"] = nengo.Connection(
            hidden.neurons, output.neurons, transform=tr["hidden_out"], synapse=syn
        )
        if guard is not None:
            a.conns["guard_out"] = nengo.Connection(
                guard.neurons, output.neurons, transform=tr["guard_out"], synapse=syn
            )
        if inp is not None:
            sl = slice(k * spec.n_in, (k + 1) * spec.n_in)
            a.conns["in_hidden"] = nengo.Connection(
                inp[sl], hidden.neurons, transform=tr["in_hidden"], synapse=syn
            )
            if guard is not None:
                # No synapse: the guard acts from the first step.
                a.conns["in_guard"] = nengo.Connection(
                    inp[sl], guard.neurons, transform=tr["in_guard"], synapse=None
                )
        if one is not None:
            a.conns["c_hidden"] = nengo.Connection(
                one, hidden.neurons, transform=tr["c_hidden"], synapse=syn
            )
            a.conns["c_out"] = nengo.Connection(
                one, output.neurons, transform=tr["c_out"], synapse=syn
            )
        agents.append(a)
    return agents


def has_constants(spec: NetworkSpec) -> bool:
    """Whether the synaptic constants ``c`` are used (foreign NIR Affine biases)."""
    return bool(np.any(spec.c_hidden != 0) or np.any(spec.c_out != 0))
