"""NIR (``nir`` 1.0.8, HDF5) export and import of :class:`NetworkSpec`: the canonical weights.

The standard flavour's graph (node names fixed; other flavours: :mod:`nir_flavours`)::

    input -> hidden_affine -> hidden (CubaLIF) -> output_affine -> output (CubaLIF)
          -> readout (Linear: each action's population summed, the value group dropped) -> out
    input -> guard_affine -> guard (LIF) -> guard_inhibition (Linear, weights <= 0) -> output

so ``argmax`` of ``out`` summed over the window is the decision (the ``neurons`` flavour, the
file before the readout node, has ``output -> out``; both read back). The guard's bias is its
Affine's (``v_leak = 0``: the same current, the guard has no synapse). For the portable
dynamics (``nir-portable``, bias through the synapse) a CubaLIF's bias is its Affine's too
(``c + bias / gain``, ``v_leak = 0``); read back as ``c`` with bias 0, the same network.

Mapping of NIR's continuous-time neurons onto Nengo's LIF (exact, per neuron):

* CubaLIF: ``tau_syn dI/dt = -I + w_in S``, ``tau_mem dv/dt = (v_leak - v) + r I``, spike when
  ``v > v_threshold``, reset to ``v_reset``. Nengo: ``I = Lowpass(tau_syn)[W x + c]``,
  ``tau_rc dv/dt = J - v`` with ``J = gain I + bias``, threshold 1, reset 0. So
  ``tau_mem = tau_rc``, ``tau_syn = tau_syn``, ``r = gain`` (``w_in = 1``), ``v_leak = bias``,
  ``v_threshold = threshold``, ``v_reset = 0``; the Affine holds ``W`` and ``c``. On import a
  ``w_in != 1`` folds into the gain and a per-neuron threshold folds into gain and bias
  (``J / threshold``); ``v_reset != 0`` is refused (Nengo resets to 0).
* LIF (the guard, no synapse): ``tau dv/dt = (v_leak - v) + r I`` with ``I`` the Affine output:
  ``tau = tau_rc``, ``r = gain``, ``v_leak = 0`` and the Affine bias ``bias / gain``.
* Spikes between layers are unit-area events (Nengo emits ``1/dt`` for one step).

What NIR does not describe is in the graph metadata: dt, steps per decision, the refractory
period (NIR neurons have none), the voltage floor, encoding (input held constant over the
window), decoding (affine map of output spike counts), the discretisation (Nengo's zero-order
hold, synapse after neurons), quantisation (none: float32) and the format version. A graph
from another tool has no such metadata and imports with the NIR semantics: no refractory period
(``tau_ref = 0``), no voltage floor (``min_voltage = -inf``), ``dt = 1 ms``, 20 steps, Q = counts
(each overridable through ``read_spec(path, **defaults)``).

Reading never executes code from the file: h5py reads data only. The file is read once, as a
regular file of bounded size, and checked in memory to be HDF5 with no external or soft links,
and with every dataset, attribute and string counted in bytes from its dtype and shape (what
reading allocates, not the compressed size on disk: a 126 KB file can otherwise hold a
gigabyte of gzip-compressed strings) before ``nir.read`` parses the same bytes; the graph is
then validated (known node types, shapes that chain, finite values) before a spec is made.
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import nir
import numpy as np

from qnm_hw.core.atomic import read_regular, write_atomic
from qnm_hw.core.errors import FileFormatError, UserError
from qnm_hw.hardware.neuromorphic.nir_flavours import (
    DEFAULT_FLAVOUR,
    FLAVOURS,
    PORTABLE_DYNAMICS,
    Chain,
    Flavour,
    chain_of,
    readout_matrix,
)
from qnm_hw.hardware.neuromorphic.nir_flavours import flavour as get_flavour
from qnm_hw.hardware.neuromorphic.spec import (
    MAX_NEURONS,
    SPEC_FORMAT_VERSION,
    GuardSpec,
    NetworkSpec,
)

FORMAT_NAME = "qnm_hw.spiking_q_network"
MAX_FILE_BYTES = 256 * 1024 * 1024
MAX_ELEMENTS = 32 * 1024 * 1024
#: Bytes a graph may hold once read (datasets, attributes and strings together).
MAX_DATA_BYTES = 256 * 1024 * 1024
MAX_VLEN_ELEMENTS = 4096
_HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"
_KNOWN = (nir.Input, nir.Output, nir.Affine, nir.Linear, nir.CubaLIF, nir.LIF)

ENCODING = "current: input vector held constant over the window, through the hidden synapse"
DECODING = (
    "population affine: Q[a] = decode_scale * (sum of the output spike counts of neurons "
    "a*population .. (a+1)*population-1 over the window) + decode_offset"
)
DUELING_DECODING = (
    "population dueling: groups of population output neurons, the last one the state value; "
    "A[a] = spike count of group a over the window, V = the last group's; "
    "Q[a] = decode_scale * (A[a] - mean(A)) + value_scale * V + decode_offset; "
    "the decision is argmax_a A[a]"
)
DISCRETISATION = (
    "nengo LIF zero-order hold, refractory with partial-step re-entry; Lowpass zero-order hold "
    "applied after the neurons each step; state 0 at the start of every decision"
)


#: What each network flavour's ``dynamics`` name means, written beside it into the file.
DYNAMICS = {
    "nengo-lif": DISCRETISATION,
    "loihi": (
        "Loihi (nengo-loihi 1.1 emulator) integer compartments under qnm_hw's bias-input "
        "mapping: 12-bit decays, 8-bit weights, whole-step refractory; see "
        "qnm_hw.hardware.neuromorphic.loihi_twin"
    ),
    "nir-cubalif": (
        "NIR's CubaLIF/LIF ODEs by forward Euler at dt, no refractory period, no voltage floor, "
        "reset to v_reset; spikes unit-area (1/dt for one step); state 0 at the start of every "
        "decision"
    ),
    "nir-portable": (
        "NIR's CubaLIF as Rockpool and Sinabs integrate it: per step the synaptic current first "
        "(forward Euler, dt/tau_syn), then the voltage from this step's current (dt/tau_mem); "
        "the neuron bias is a current through the synapse (Affine bias, v_leak 0); floor(v) "
        "spikes when v >= v_threshold, reset by subtraction; the guard has no synapse; spikes "
        "unit-area; no refractory period, no voltage floor; state 0 at the start of every "
        "decision (qnm_hw.hardware.neuromorphic.dynamics.NIRPortable)"
    ),
    "nir-portable-zero": (
        "as nir-portable, but one spike when v > v_threshold and reset to v_reset (0), as Norse "
        "and snnTorch reset"
    ),
}


def _full(n: int, v: float) -> np.ndarray:
    return np.full(n, v, dtype=np.float32)


def _metadata(s: NetworkSpec, fl: Flavour) -> dict[str, Any]:
    """What NIR does not describe (module docstring), and which flavour the graph is."""
    meta: dict[str, Any] = {
        "format": FORMAT_NAME,
        "format_version": SPEC_FORMAT_VERSION,
        "flavour": fl.name,
        "reader": fl.reader,
        "run": fl.run,
        "dt": float(s.dt),
        "steps": int(s.steps),
        "tau_ref": float(s.tau_ref),
        "min_voltage": float(s.min_voltage),
        "decode_scale": float(s.decode_scale),
        "decode_offset": float(s.decode_offset),
        "population": int(s.population),
        "value_group": bool(s.value_group),
        "value_scale": float(s.value_scale),
        "n_guard": int(s.n_guard),
        "tau_mem": float(s.tau_rc),
        "tau_syn": float(s.tau_syn),
        "encoding": ENCODING,
        "decoding": DUELING_DECODING if s.value_group else DECODING,
        "dynamics": s.dynamics,
        "discretisation": DYNAMICS.get(s.dynamics, s.dynamics),
        "quantisation": "none (float32)",
    }
    if s.guard is not None:
        meta["guard_labels"] = "\n".join(s.guard.labels)
    return meta


def _layer(s: NetworkSpec, w, c, gain, bias) -> tuple[nir.Affine, nir.CubaLIF]:
    """Affine + CubaLIF of one layer; a bias through the synapse is the Affine's (v_leak 0)."""
    n = w.shape[0]
    through_synapse = s.dynamics in PORTABLE_DYNAMICS
    c = c + bias / gain if through_synapse else c
    v_leak = np.zeros(n, dtype=np.float32) if through_synapse else bias.copy()
    cuba = nir.CubaLIF(
        tau_syn=_full(n, s.tau_syn),
        tau_mem=_full(n, s.tau_rc),
        r=gain.copy(),
        v_leak=np.asarray(v_leak, dtype=np.float32),
        v_threshold=_full(n, s.threshold),
        v_reset=_full(n, 0.0),
        w_in=_full(n, 1.0),
    )
    return nir.Affine(weight=w.copy(), bias=np.asarray(c, dtype=np.float32)), cuba


def to_graph(spec: NetworkSpec, flavour: str = DEFAULT_FLAVOUR) -> nir.NIRGraph:
    """The NIR graph of a spec in ``flavour`` (see module docstring and :mod:`nir_flavours`).

    Raises:
        UserError: unknown flavour, or a reader flavour for dynamics it does not carry.
    """
    s = spec.validate()
    fl = get_flavour(flavour, s.dynamics)
    meta = _metadata(s, fl)
    if fl.build is not None:
        graph = fl.build(chain_of(s))
        graph.metadata = meta
        return graph
    n_o = s.n_out
    aff_h, hidden = _layer(s, s.w_hidden, s.c_hidden, s.gain_hidden, s.b_hidden)
    aff_o, output = _layer(s, s.w_out, s.c_out, s.gain_out, s.b_out)
    nodes: dict[str, nir.NIRNode] = {
        "input": nir.Input(input_type={"input": np.array([s.n_in])}),
        "hidden_affine": aff_h,
        "hidden": hidden,
        "output_affine": aff_o,
        "output": output,
    }
    edges = [("input", "hidden_affine"), ("hidden_affine", "hidden")]
    edges += [("hidden", "output_affine"), ("output_affine", "output")]
    if fl.name == "neurons":
        edges.append(("output", "out"))
    else:  # the decision in the graph: each action's population summed, the value group dropped
        nodes["readout"] = nir.Linear(weight=readout_matrix(s.n_actions, s.population, n_o))
        edges += [("output", "readout"), ("readout", "out")]
    n_out = n_o if fl.name == "neurons" else s.n_actions
    nodes["out"] = nir.Output(output_type={"output": np.array([n_out])})
    if s.guard is not None:
        g, n_g = s.guard, s.guard.n_guard
        # No synapse: a bias in the Affine is the same current as v_leak, and readers take it.
        nodes["guard_affine"] = nir.Affine(weight=g.w_in.copy(), bias=(g.bias / g.gain))
        nodes["guard"] = nir.LIF(
            tau=_full(n_g, s.tau_rc),
            r=g.gain.copy(),
            v_leak=_full(n_g, 0.0),
            v_threshold=_full(n_g, s.threshold),
            v_reset=_full(n_g, 0.0),
        )
        nodes["guard_inhibition"] = nir.Linear(weight=g.w_out.copy())
        edges += [
            ("input", "guard_affine"),
            ("guard_affine", "guard"),
            ("guard", "guard_inhibition"),
            ("guard_inhibition", "output"),
        ]
    return nir.NIRGraph(nodes=nodes, edges=edges, metadata=meta)


def write_spec(spec: NetworkSpec, path: str | Path, flavour: str = DEFAULT_FLAVOUR) -> Path:
    """Write ``spec`` to ``path`` as NIR HDF5 in ``flavour``, atomically (temp, fsync, rename).

    Raises:
        UserError: unknown flavour, or a reader flavour for dynamics it does not carry (before
            anything is written).
    """
    graph = to_graph(spec, flavour)
    old_nir = FLAVOURS[flavour].nir_1_0_4

    def write(p: Path) -> None:
        nir.write(p, graph)
        if old_nir:  # nir <= 1.0.4 has no v_reset: its LIF refuses the field
            with h5py.File(p, "a") as f:
                for node in f["node"]["nodes"].values():
                    if "v_reset" in node:
                        del node["v_reset"]

    return write_atomic(path, write)


# ---------------------------------------------------------------------------------- reading
def _fail(path: Path, what: str) -> FileFormatError:
    return FileFormatError(f"{path}: {what}")


class _Budget:
    """Bytes the parsed graph will hold, counted from dtypes and shapes before reading."""

    def __init__(self, path: Path) -> None:
        self.path, self.bytes, self.values = path, 0, 0

    def add(self, what: str, nbytes: int, values: int) -> None:
        self.bytes += nbytes
        self.values += values
        if self.bytes > MAX_DATA_BYTES or self.values > MAX_ELEMENTS:
            raise _fail(
                self.path,
                f"{what} takes the graph to {self.bytes} bytes in {self.values} values once "
                f"read, over the {MAX_DATA_BYTES}-byte / {MAX_ELEMENTS}-value limit "
                "(decompression bomb?); refused before reading it",
            )


def _vlen_bytes(read_one: Any, count: int, budget: _Budget, what: str) -> None:
    """Count a variable-length string field element by element (each at most the file)."""
    if count > MAX_VLEN_ELEMENTS:
        raise _fail(budget.path, f"{what} holds {count} variable-length strings; refused")
    for i in range(count):
        value = read_one(i)
        budget.add(what, len(value) if isinstance(value, bytes | str) else 0, 1)


def _count_dataset(obj: h5py.Dataset, full: str, budget: _Budget, bad: list[str]) -> None:
    if obj.is_virtual or obj.external:
        bad.append(f"{full} refers to data outside the file")
        return
    if obj.dtype.kind not in "fiubSO":
        bad.append(f"{full} has unsupported dtype {obj.dtype}")
        return
    count = int(np.prod(obj.shape, dtype=np.int64)) if obj.shape else 1
    if obj.dtype.kind == "O":
        if h5py.check_string_dtype(obj.dtype) is None:
            bad.append(f"{full} holds variable-length data other than strings")
            return
        # A variable-length string's bytes are not in its dtype: each lives in the file's heap
        # (uncompressed), but many elements may point at one large heap object.
        budget.add(full, count * 16, 0)
        index = list(np.ndindex(obj.shape)) if count <= MAX_VLEN_ELEMENTS else []
        _vlen_bytes(lambda i: obj[index[i]], count, budget, full)
        return
    budget.add(full, count * obj.dtype.itemsize, count)


def _count_attributes(obj: Any, full: str, budget: _Budget, bad: list[str]) -> None:
    for name in obj.attrs:
        aid = h5py.h5a.open(obj.id, name.encode("utf-8") if isinstance(name, str) else name)
        dtype = aid.dtype
        count = int(np.prod(aid.shape, dtype=np.int64)) if aid.shape else 1
        what = f"attribute {full}@{name}"
        if dtype.kind == "O":
            if h5py.check_string_dtype(dtype) is None or count != 1:
                bad.append(f"{what} holds variable-length data")
                continue
            _vlen_bytes(lambda i, n=name: obj.attrs[n], 1, budget, what)
        elif dtype.kind not in "fiubS":
            bad.append(f"{what} has unsupported dtype {dtype}")
        else:
            budget.add(what, count * dtype.itemsize, count)


def _precheck(data: bytes, path: Path) -> None:
    """Structure and size checks on the file's bytes before any parser reads its data.

    Every dataset and attribute is counted as ``itemsize x elements`` from its declared dtype
    and shape (what reading it allocates, whatever its compressed size on disk), and every
    variable-length string by its length, before ``nir.read`` materialises anything.
    """
    if data[:8] != _HDF5_MAGIC:
        raise _fail(path, "is not an HDF5 file (a NIR graph must be HDF5 written by nir.write)")
    budget, bad = _Budget(path), []
    try:
        with h5py.File(io.BytesIO(data), "r") as f:
            if "node" not in f or not isinstance(f.get("node", getlink=True), h5py.HardLink):
                raise _fail(path, "has no NIR 'node' group; not a NIR graph")

            def visit(name: str, group: h5py.Group) -> None:
                _count_attributes(group, name or "/", budget, bad)
                for key in group:
                    link = group.get(key, getlink=True)
                    full = f"{name}/{key}"
                    if not isinstance(link, h5py.HardLink):
                        bad.append(f"{full} is a {type(link).__name__}")
                        continue
                    obj = group[key]
                    if isinstance(obj, h5py.Group):
                        visit(full, obj)
                    elif isinstance(obj, h5py.Dataset):
                        _count_attributes(obj, full, budget, bad)
                        _count_dataset(obj, full, budget, bad)
                    else:
                        bad.append(f"{full} is a {type(obj).__name__}")

            visit("", f)
    except FileFormatError:
        raise
    except Exception as err:  # h5py raises OSError/KeyError/RuntimeError on damaged files
        raise _fail(path, f"is a damaged or truncated HDF5 file ({type(err).__name__})") from None
    if bad:
        raise _fail(path, f"contains links, external or unsupported data, refused: {bad[0]}")


def _meta_value(v: Any) -> Any:
    if isinstance(v, bytes):
        return v.decode("utf-8", errors="replace")
    if isinstance(v, np.ndarray) and v.shape == ():
        v = v[()]
    if isinstance(v, np.generic):
        return v.item()
    return v


def _arr(node: Any, name: str, n: int, path: Path, label: str) -> np.ndarray:
    v = np.asarray(getattr(node, name), dtype=np.float64)
    v = np.broadcast_to(v, (n,)) if v.shape in ((), (1,)) else v
    if v.shape != (n,):
        raise _fail(path, f"{label}.{name} has shape {v.shape}, expected ({n},)")
    if not np.all(np.isfinite(v)):
        raise _fail(path, f"{label}.{name} contains NaN or infinite values")
    return v


def _weights(node: Any, path: Path, label: str) -> tuple[np.ndarray, np.ndarray]:
    w = np.asarray(node.weight, dtype=np.float64)
    if w.ndim != 2:
        raise _fail(path, f"{label} weight must be 2-D, has shape {w.shape}")
    b = (
        np.asarray(node.bias, dtype=np.float64)
        if isinstance(node, nir.Affine)
        else np.zeros(w.shape[0])
    )
    b = np.broadcast_to(b, (w.shape[0],)) if b.shape in ((), (1,)) else b
    if b.shape != (w.shape[0],):
        raise _fail(path, f"{label} bias has shape {b.shape}, expected ({w.shape[0]},)")
    if not (np.all(np.isfinite(w)) and np.all(np.isfinite(b))):
        raise _fail(path, f"{label} contains NaN or infinite weights")
    return w, b


def _neurons(node: Any, n: int, path: Path, label: str) -> dict[str, np.ndarray]:
    """Per-neuron gain, bias, tau_mem (and tau_syn for CubaLIF), thresholds folded in."""
    cuba = isinstance(node, nir.CubaLIF)
    tau = _arr(node, "tau_mem" if cuba else "tau", n, path, label)
    r = _arr(node, "r", n, path, label)
    v_leak = _arr(node, "v_leak", n, path, label)
    th = _arr(node, "v_threshold", n, path, label)
    reset = _arr(node, "v_reset", n, path, label)
    w_in = _arr(node, "w_in", n, path, label) if cuba else np.ones(n)
    if np.any(reset != 0):
        raise _fail(path, f"{label}.v_reset must be 0 (Nengo's LIF resets to 0)")
    if np.any(th <= 0) or np.any(tau <= 0):
        raise _fail(path, f"{label}: v_threshold and time constants must be > 0")
    gain = r * w_in
    if np.any(gain <= 0):
        raise _fail(path, f"{label}: r * w_in must be > 0 for every neuron")
    out = {"gain": gain / th, "bias": v_leak / th, "tau": tau}
    if cuba:
        out["tau_syn"] = _arr(node, "tau_syn", n, path, label)
        if np.any(out["tau_syn"] <= 0):
            raise _fail(path, f"{label}.tau_syn must be > 0")
    return out


def _uniform(values: list[np.ndarray], path: Path, what: str) -> float:
    allv = np.concatenate(values)
    if not np.allclose(allv, allv[0], rtol=1e-6, atol=0):
        raise _fail(
            path,
            f"{what} differs between neurons; the Nengo and Loihi LIF take one value per network "
            "here (re-export with a single value)",
        )
    return float(allv[0])


@dataclass
class _Topology:
    """The checked shape of a spiking Q-network graph: which node is which layer."""

    nodes: dict[str, Any]
    pred: dict[str, list[str]]
    inp: str
    out: str
    output: str  # the output CubaLIF layer
    hidden: tuple[str, str]  # (Affine into the output, hidden CubaLIF)
    guard: tuple[str, str] | None  # (Affine into the output, guard LIF)
    readout: str | None = None  # the Linear/Affine between the output layer and Output

    def single(self, name: str, kind: tuple[type, ...], what: str, path: Path) -> str:
        """The one predecessor of ``name``, which must be of ``kind``."""
        pred = self.pred[name]
        if len(pred) != 1 or not isinstance(self.nodes[pred[0]], kind):
            raise _fail(
                path, f"{what} of {name!r} must be one {'/'.join(k.__name__ for k in kind)}"
            )
        return pred[0]


def _check_nodes(nodes: dict[str, Any], edges: list, path: Path) -> None:
    for name, node in nodes.items():
        if not isinstance(node, _KNOWN):
            raise _fail(
                path,
                f"node {name!r} is a {type(node).__name__}; supported: "
                "Input, Affine/Linear, CubaLIF, LIF, Output",
            )
    if len(nodes) > 64 or len(edges) > 128:
        raise _fail(path, "graph has too many nodes for a spiking Q-network")
    for a, b in edges:
        if a not in nodes or b not in nodes:
            raise _fail(path, f"edge {a!r} -> {b!r} names a missing node")


def _topology(graph: nir.NIRGraph, path: Path) -> _Topology:
    """Input -> Affine -> CubaLIF hidden -> Affine -> CubaLIF output -> Output, maybe a guard."""
    nodes, edges = graph.nodes, list(graph.edges)
    _check_nodes(nodes, edges, path)
    pred: dict[str, list[str]] = {n: [] for n in nodes}
    for a, b in edges:
        pred[b].append(a)
    inputs = [n for n, v in nodes.items() if isinstance(v, nir.Input)]
    outputs = [n for n, v in nodes.items() if isinstance(v, nir.Output)]
    if len(inputs) != 1 or len(outputs) != 1:
        raise _fail(path, "a spiking Q-network has exactly one Input and one Output node")
    inp, out = inputs[0], outputs[0]
    readout = None
    if len(pred[out]) == 1 and isinstance(nodes[pred[out][0]], nir.Affine | nir.Linear):
        readout = pred[out][0]
        feed = pred[readout]
    else:
        feed = pred[out]
    if len(feed) != 1 or not isinstance(nodes[feed[0]], nir.CubaLIF):
        raise _fail(
            path, "the Output node must be fed by one CubaLIF output layer (or its readout)"
        )
    o_name = feed[0]
    topo = _Topology(nodes, pred, inp, out, o_name, ("", ""), None, readout)
    # The output layer: one excitatory path from a CubaLIF hidden layer, maybe one guard path.
    hid_path = None
    for aff in pred[o_name]:
        if not isinstance(nodes[aff], nir.Affine | nir.Linear):
            raise _fail(path, f"{o_name!r} is fed by {type(nodes[aff]).__name__}; expected Affine")
        src = topo.single(aff, (nir.CubaLIF, nir.LIF), "the input", path)
        if isinstance(nodes[src], nir.CubaLIF):
            if hid_path:
                raise _fail(path, "more than one hidden CubaLIF layer feeds the output")
            hid_path = (aff, src)
        else:
            if topo.guard:
                raise _fail(path, "more than one LIF guard population feeds the output")
            topo.guard = (aff, src)
    if hid_path is None:
        raise _fail(path, "no Affine -> CubaLIF hidden layer feeds the output layer")
    topo.hidden = hid_path
    return topo


def _guard(
    topo: _Topology, graph: nir.NIRGraph, path: Path, n_in: int, n_o: int
) -> tuple[GuardSpec | None, np.ndarray | None]:
    """The guard population, if the graph has one, and its membrane time constants."""
    if topo.guard is None:
        return None, None
    aff_go, g_name = topo.guard
    aff_gi = topo.single(g_name, (nir.Affine, nir.Linear), "the input", path)
    if topo.single(aff_gi, (nir.Input,), "the input", path) != topo.inp:
        raise _fail(path, "the guard's Affine must be fed by the Input node")
    w_gi, c_g = _weights(topo.nodes[aff_gi], path, aff_gi)
    w_go, c_go = _weights(topo.nodes[aff_go], path, aff_go)
    n_g = w_gi.shape[0]
    if w_gi.shape[1] != n_in or w_go.shape != (n_o, n_g):
        raise _fail(path, f"guard shapes do not chain: {w_gi.shape}, {w_go.shape}")
    if np.any(c_go != 0):
        raise _fail(path, f"{aff_go} bias must be 0 (it would bypass the guard)")
    if np.any(w_go > 0):
        raise _fail(path, f"{aff_go}: guard weights must be inhibitory (<= 0)")
    gp = _neurons(topo.nodes[g_name], n_g, path, g_name)
    labels = str(_meta_value(graph.metadata.get("guard_labels", ""))).split("\n")
    # The guard has no synapse: its Affine bias is a constant current, fold it into bias.
    guard = GuardSpec(
        w_in=w_gi.astype(np.float32),
        gain=gp["gain"].astype(np.float32),
        bias=(gp["bias"] + gp["gain"] * c_g).astype(np.float32),
        w_out=w_go.astype(np.float32),
        labels=tuple(labels) if len(labels) == n_g else (),
    )
    return guard, gp["tau"]


def _params(graph: nir.NIRGraph, path: Path, defaults: dict[str, Any]) -> tuple[dict, dict]:
    """Window and decoding parameters: ours from the metadata, else defaults; and the metadata."""
    meta = {k: _meta_value(v) for k, v in (graph.metadata or {}).items()}
    ours = meta.get("format") == FORMAT_NAME
    if ours and meta.get("format_version") != SPEC_FORMAT_VERSION:
        raise _fail(
            path,
            f"format_version {meta.get('format_version')!r} is not {SPEC_FORMAT_VERSION}; "
            "re-export it with this version of qnm-hw",
        )
    params: dict[str, Any] = {
        "dt": 1e-3,
        "steps": 20,
        "tau_ref": 0.0,
        "min_voltage": -math.inf,
        "decode_scale": 1.0,
        "decode_offset": 0.0,
        "population": 1,
        "value_group": False,
        "value_scale": 1.0,
    }
    # A foreign graph means what NIR says: its own CubaLIF dynamics.
    params["dynamics"] = str(meta.get("dynamics", "nengo-lif")) if ours else "nir-cubalif"
    if ours:
        for k in params:
            if k in meta:
                params[k] = meta[k]
    params.update(defaults)
    try:
        params["steps"] = int(params["steps"])
        params["population"] = int(params["population"])
        for k in ("dt", "tau_ref", "min_voltage", "decode_scale", "decode_offset", "value_scale"):
            params[k] = float(params[k])
        if not isinstance(params["value_group"], bool | np.bool_):
            raise TypeError("value_group")
        params["value_group"] = bool(params["value_group"])
    except (TypeError, ValueError):
        raise _fail(
            path, "metadata dt/steps/tau_ref/min_voltage/decoding are not numbers"
        ) from None
    return params, meta


def _readout(node: Any, n_o: int, path: Path, label: str) -> tuple[int, bool, int]:
    """``(population, value_group, n_actions)`` of a readout node that sums action groups."""
    w, b = _weights(node, path, label)
    n_a = w.shape[0]
    population = n_o // n_a if n_a else 0
    for pop, value in ((population, False), (n_o // (n_a + 1), True)):
        if pop >= 1 and n_a * pop + int(value) * pop == n_o and not np.any(b):
            if np.array_equal(w, readout_matrix(n_a, pop, n_o)):
                return pop, value, n_a
    raise _fail(
        path,
        f"{label} ({w.shape}) is not a readout: each row must sum one action's consecutive "
        "group of output neurons (ones), the groups of equal size, the value group dropped",
    )


def _check_readout(topo: _Topology, params: dict, ours: bool, n_o: int, path: Path) -> None:
    """The readout node agrees with the decoding (ours) or gives it (a foreign graph)."""
    out_shape = int(np.prod(np.asarray(topo.nodes[topo.out].output_type["output"])))
    if topo.readout is None:
        if out_shape != n_o:
            raise _fail(path, f"Output node has {out_shape} values, output layer {n_o} neurons")
        return
    pop, value, n_a = _readout(topo.nodes[topo.readout], n_o, path, topo.readout)
    if out_shape != n_a:
        raise _fail(path, f"Output node has {out_shape} values, the readout {n_a} actions")
    if ours and (params["population"], params["value_group"]) != (pop, value):
        raise _fail(
            path,
            f"the readout sums groups of {pop} (value group: {value}); the metadata says "
            f"population {params['population']}, value_group {params['value_group']}",
        )
    params["population"], params["value_group"] = pop, value


def _from_topology(graph: nir.NIRGraph, path: Path, defaults: dict) -> NetworkSpec:
    """A spec from the standard (or a foreign) graph: branches found by node type."""
    topo = _topology(graph, path)
    nodes, inp, o_name = topo.nodes, topo.inp, topo.output
    aff_o, h_name = topo.hidden
    aff_h = topo.single(h_name, (nir.Affine, nir.Linear), "the input", path)
    if topo.single(aff_h, (nir.Input,), "the input", path) != inp:
        raise _fail(path, "the hidden layer's Affine must be fed by the Input node")
    w_h, c_h = _weights(nodes[aff_h], path, aff_h)
    w_o, c_o = _weights(nodes[aff_o], path, aff_o)
    n_in = int(np.prod(np.asarray(nodes[inp].input_type["input"])))
    n_h, n_o = w_h.shape[0], w_o.shape[0]
    if not (1 <= n_in <= MAX_NEURONS and n_h <= MAX_NEURONS and n_o <= MAX_NEURONS):
        raise _fail(path, "layer sizes out of range")
    if w_h.shape[1] != n_in or w_o.shape[1] != n_h:
        raise _fail(
            path,
            f"shapes do not chain: input {n_in}, {aff_h} {w_h.shape}, {aff_o} {w_o.shape}",
        )
    hp = _neurons(nodes[h_name], n_h, path, h_name)
    op = _neurons(nodes[o_name], n_o, path, o_name)
    guard, guard_tau = _guard(topo, graph, path, n_in, n_o)
    taus = [hp["tau"], op["tau"]] + ([] if guard_tau is None else [guard_tau])
    params, meta = _params(graph, path, defaults)
    _check_readout(topo, params, meta.get("format") == FORMAT_NAME, n_o, path)
    params.update({k: defaults[k] for k in ("population", "value_group") if k in defaults})
    return NetworkSpec(
        w_hidden=w_h.astype(np.float32),
        b_hidden=hp["bias"].astype(np.float32),
        gain_hidden=hp["gain"].astype(np.float32),
        w_out=w_o.astype(np.float32),
        b_out=op["bias"].astype(np.float32),
        gain_out=op["gain"].astype(np.float32),
        c_hidden=c_h.astype(np.float32),
        c_out=c_o.astype(np.float32),
        guard=guard,
        tau_rc=_uniform(taus, path, "tau_mem"),
        tau_syn=_uniform([hp["tau_syn"], op["tau_syn"]], path, "tau_syn"),
        threshold=1.0,
        metadata={"source": str(path), "nir_metadata": meta},
        **params,
    )


def _from_chain(graph: nir.NIRGraph, path: Path, fl: Flavour, defaults: dict) -> NetworkSpec:
    """A spec from one of our reader-flavour chains; the file must be exactly what we write."""
    params, meta = _params(graph, path, defaults)
    try:
        n_g, tau_rc, tau_syn = int(meta["n_guard"]), float(meta["tau_mem"]), float(meta["tau_syn"])
        n1 = int(np.asarray(graph.nodes["l1_affine"].weight).shape[0])
        labels = str(meta.get("guard_labels", "")).split("\n")
    except (KeyError, TypeError, ValueError, AttributeError, IndexError):
        raise _fail(
            path,
            f"is a {fl.name}-flavour graph without its l1_affine node or metadata "
            "(n_guard, tau_mem, tau_syn)",
        ) from None
    dt, n_h = params["dt"], n1 - n_g
    if not (0 < n_h <= MAX_NEURONS and 0 <= n_g and tau_rc > 0 and tau_syn > 0):
        raise _fail(path, "layer sizes or time constants out of range")
    z = np.zeros(0)
    ki1 = np.concatenate([np.full(n_h, dt / tau_syn), np.ones(n_g)])
    c = Chain(z, z, z, ki1, z, z, z, z, kv=dt / tau_rc, ki=dt / tau_syn, dt=dt)
    try:
        fl.back(graph, c)  # type: ignore[misc]
    except (KeyError, AttributeError, ValueError, TypeError, IndexError):
        raise _fail(path, f"is not a {fl.name}-flavour graph qnm-hw wrote") from None
    h, g = slice(0, n_h), slice(n_h, n1)
    f = lambda a: np.asarray(a, dtype=np.float32)  # noqa: E731
    guard = None
    if n_g:
        guard = GuardSpec(
            w_in=f(c.w1[g]),
            gain=f(c.g1[g]),
            bias=f(c.g1[g] * c.c1[g]),
            w_out=f(c.w2[:, g]),
            labels=tuple(labels) if len(labels) == n_g else (),
        )
    spec = NetworkSpec(
        w_hidden=f(c.w1[h]),
        b_hidden=f(c.g1[h] * c.c1[h]),
        gain_hidden=f(c.g1[h]),
        w_out=f(c.w2[:, h]),
        b_out=f(c.g2 * c.c2),
        gain_out=f(c.g2),
        c_hidden=np.zeros(n_h, dtype=np.float32),
        c_out=np.zeros(len(c.c2), dtype=np.float32),
        guard=guard,
        tau_rc=tau_rc,
        tau_syn=tau_syn,
        threshold=1.0,
        metadata={"source": str(path), "nir_metadata": meta},
        **params,
    )
    _same_graph(graph, fl.build(chain_of(_validated(spec, path))), path, fl.name)  # type: ignore[misc]
    return spec


_FIELDS = ("weight", "bias", "tau", "tau_syn", "tau_mem", "r", "v_leak", "v_threshold", "w_in")


def _same_graph(got: nir.NIRGraph, want: nir.NIRGraph, path: Path, name: str) -> None:
    """``got`` has ``want``'s nodes, types, edges and (float32-close) parameters."""
    bad = sorted(set(got.nodes) ^ set(want.nodes))
    if not bad and sorted(map(tuple, got.edges)) != sorted(map(tuple, want.edges)):
        bad = ["edges"]
    for key in [] if bad else want.nodes:
        a, b = got.nodes[key], want.nodes[key]
        if type(a) is not type(b):
            bad.append(key)
            continue
        for field in _FIELDS:
            if hasattr(b, field) and getattr(b, field) is not None:
                x = np.asarray(getattr(a, field), dtype=np.float64)
                y = np.asarray(getattr(b, field), dtype=np.float64)
                if x.shape != y.shape or not np.allclose(x, y, rtol=1e-4, atol=1e-6):
                    bad.append(f"{key}.{field}")
    if bad:
        raise _fail(
            path,
            f"is not the {name}-flavour graph of the network it describes ({bad[0]} differs); "
            "re-export it with qnm-hw export --flavour",
        )


def _validated(spec: NetworkSpec, path: Path) -> NetworkSpec:
    try:
        return spec.validate()
    except UserError as err:
        raise _fail(path, f"does not describe a valid network: {err}") from None


def from_graph(graph: nir.NIRGraph, path: Path, **defaults: Any) -> NetworkSpec:
    """Validate a NIR graph and make a :class:`NetworkSpec` (see module docstring).

    Our own files name their flavour in the metadata; a reader flavour's chain is read back
    through :mod:`nir_flavours` and must be exactly the graph that flavour writes for the
    network it describes. Everything else is read by node type (the standard layout).
    """
    meta = {k: _meta_value(v) for k, v in (graph.metadata or {}).items()}
    fl = FLAVOURS.get(str(meta.get("flavour"))) if meta.get("format") == FORMAT_NAME else None
    if fl is not None and fl.back is not None:
        return _validated(_from_chain(graph, path, fl, defaults), path)
    return _validated(_from_topology(graph, path, defaults), path)


def read_spec(path: str | Path, **defaults: Any) -> NetworkSpec:
    """Read, check and validate a NIR file; raises FileFormatError on anything wrong."""
    path = Path(path)
    return spec_from_bytes(read_regular(path, MAX_FILE_BYTES, "NIR file"), path, **defaults)


def spec_from_bytes(data: bytes, path: Path, **defaults: Any) -> NetworkSpec:
    """Check and validate a NIR file already read (``path`` names it in messages)."""
    if len(data) > MAX_FILE_BYTES:
        raise _fail(path, f"is {len(data)} bytes, over the {MAX_FILE_BYTES}-byte limit")
    _precheck(data, path)
    try:
        graph = nir.read(io.BytesIO(data))  # the bytes checked above, not the path again
    except Exception as err:  # nir raises many types on malformed graphs; none is our fault
        raise _fail(path, f"is not a readable NIR graph ({type(err).__name__}: {err})") from None
    if not isinstance(graph, nir.NIRGraph):
        raise _fail(path, "does not hold a NIR graph")
    return from_graph(graph, path, **defaults)
