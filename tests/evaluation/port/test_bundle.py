"""Export writes a verified, code-free bundle; hostile bundles are refused with exit 2."""

import hashlib
import json
import pickle
import re
import struct

import h5py
import numpy as np
import pytest
from qiskit import qasm3

from qnm_hw.core.errors import FileFormatError, UserError
from qnm_hw.env.layout import OBS_DIM
from qnm_hw.evaluation.bundle import FILES, export_bundle, load_bundle
from qnm_hw.hardware.neuromorphic import NetworkSpec
from qnm_hw.hardware.neuromorphic.nir_io import write_spec
from tests.conftest import assert_clean_user_error
from tests.fuzz_mutations import FUZZ_CASES


def _rehash(bundle, name):
    m = json.loads((bundle / "manifest.json").read_text())
    data = (bundle / name).read_bytes()
    m["files"][name].update(sha256=hashlib.sha256(data).hexdigest(), bytes=len(data))
    (bundle / "manifest.json").write_text(json.dumps(m))


def _edit_manifest(bundle, fn):
    m = json.loads((bundle / "manifest.json").read_text())
    fn(m)
    (bundle / "manifest.json").write_text(json.dumps(m))


def test_export_writes_every_file_with_valid_hashes_and_no_pickle(exported, trained_run):
    m = json.loads((exported / "manifest.json").read_text())
    assert m["format_version"] == 2 and m["environment"]["name"] == "forest_uav_v0"
    assert m["layout"]["obs_dim"] == OBS_DIM and m["layout"]["n_actions"] == 9
    assert {e["role"] for e in m["files"].values()} == set(FILES)
    for name, entry in m["files"].items():
        data = (exported / name).read_bytes()
        assert hashlib.sha256(data).hexdigest() == entry["sha256"]
        assert data[:1] != b"\x80"  # no pickle anywhere
    assert (exported / "network.nir").read_bytes()[:8] == b"\x89HDF\r\n\x1a\n"
    assert m["training"]["config"]["env"]["size"] == [12, 12, 5]
    b = load_bundle(exported)
    # The QPY and OpenQASM 3 circuits are the planner's template; the parameters round-trip.
    from qnm_hw.runs.directory import RunDirectory

    ckpt = RunDirectory(trained_run).load_latest()[1]
    assert b.planner_state["params"] == ckpt.state["planner"]["params"]
    parsed = qasm3.loads(b.qasm)
    assert parsed.num_parameters == b.template.num_parameters
    assert parsed.num_qubits == b.template.num_qubits == 6
    assert np.asarray(b.planner_state["params"]).shape == (2, m["planner"]["num_params"])
    assert b.spec.n_in == OBS_DIM + m["layout"]["plan_feature_dim"]
    assert b.policy["safety"]["delta"] == 0.02
    assert not list(exported.parent.glob(".policy.*"))  # no temp folder left behind


def test_export_refuses_an_existing_out_and_non_runs(cli, exported, tmp_path, trained_run):
    assert_clean_user_error(
        cli("export", "--run", str(trained_run), "--out", str(exported)), "already exists"
    )
    assert_clean_user_error(
        cli("export", "--run", str(tmp_path), "--out", str(tmp_path / "b")), "not a run directory"
    )
    with pytest.raises(UserError):
        export_bundle(trained_run, exported)


def _flip_byte(b):
    data = bytearray((b / "network.nir").read_bytes())
    data[-100] ^= 0xFF
    (b / "network.nir").write_bytes(bytes(data))


def _truncate(b):
    p = b / "network.nir"
    p.write_bytes(p.read_bytes()[:4000])
    _rehash(b, "network.nir")


def _pickle_as(name):
    def edit(b):
        (b / name).write_bytes(pickle.dumps({"x": np.zeros(3)}))
        _rehash(b, name)

    return edit


def _traversal(b):
    def fn(m):
        m["files"]["../../etc/passwd"] = m["files"].pop("policy.json")

    _edit_manifest(b, fn)


def _wrong_network(b):
    spec = NetworkSpec.random(30, 8, 9, seed=1)
    (b / "network.nir").unlink()
    write_spec(spec, b / "network.nir")
    _rehash(b, "network.nir")


def _wrong_layout(b):
    _edit_manifest(b, lambda m: m["layout"].__setitem__("obs_dim", 40))


def _version(b):
    _edit_manifest(b, lambda m: m.__setitem__("format_version", 7))


def _wrong_agents(b):
    def fn(m):
        m["training"]["config"]["env"]["n_agents"] = 3

    _edit_manifest(b, fn)


def _hdf5_link(b):
    p = b / "network.nir"
    with h5py.File(p, "a") as f:
        f["node"]["evil"] = h5py.ExternalLink("/etc/passwd", "/")
    _rehash(b, "network.nir")


def _edit_json(name, fn):
    def edit(b):
        data = json.loads((b / name).read_text())
        fn(data)
        (b / name).write_text(json.dumps(data))
        _rehash(b, name)

    return edit


def _nir_bomb(b):
    """A gzip-compressed 16 x 64 MiB string dataset in the graph metadata: ~100 KB on disk."""
    p = b / "network.nir"
    with h5py.File(p, "a") as f:
        d = (
            f["node"]
            .require_group("metadata")
            .create_dataset(
                "bomb", shape=(16,), dtype=h5py.string_dtype(length=64 << 20), compression="gzip"
            )
        )
        d[0] = b"A" * 1024  # one element written (compressed); the rest is the fill value
    assert p.stat().st_size < 1 << 20
    _rehash(b, "network.nir")


def _fifo_file(b):
    import os

    (b / "planner.json").unlink()
    os.mkfifo(b / "planner.json")


def _qpy_field(offset, fmt, value):
    """planner.qpy with one header field overwritten (QPY 17 offsets), manifest rehashed."""

    def edit(b):
        raw = bytearray((b / "planner.qpy").read_bytes())
        assert raw[6] == 17, "these offsets are QPY version 17's"
        struct.pack_into(fmt, raw, offset, value)
        (b / "planner.qpy").write_bytes(bytes(raw))
        _rehash(b, "planner.qpy")

    return edit


#: planner.qpy headers that make qiskit's reader allocate or loop (the first aborted the
#: process with SIGABRT): each is refused by our own header check before qpy.load.
QPY_HOSTILE = {
    "qpy num_qubits 2^32-1": (_qpy_field(33, "!I", 2**32 - 1), "declares 4294967295 qubits"),
    "qpy num_qubits 7": (_qpy_field(33, "!I", 7), "declares 7 qubits"),
    "qpy num_clbits 2^32-1": (_qpy_field(37, "!I", 2**32 - 1), "refused before parsing"),
    "qpy num_instructions 2^64-1": (_qpy_field(53, "!Q", 2**64 - 1), "more than the file"),
    "qpy num_registers 2^32-1": (_qpy_field(49, "!I", 2**32 - 1), "more than the file"),
    "qpy metadata_size 2^63": (_qpy_field(41, "!Q", 2**63), "more than the file"),
    "qpy num_vars 2^31": (_qpy_field(61, "!I", 2**31), "refused before parsing"),
    "qpy two programs": (_qpy_field(10, "!Q", 2), "holds 2 programs"),
    "qpy 2^64-1 programs": (_qpy_field(10, "!Q", 2**64 - 1), "programs, not 1"),
    "qpy program table offset": (_qpy_field(20, "!Q", 2**40), "program table points"),
    "qpy unknown version": (_qpy_field(6, "!B", 99), "QPY version 99"),
    "qpy not a circuit": (_qpy_field(19, "!c", b"s"), "not a circuit"),
    "qpy register of 2^32-1 bits": (_qpy_field(89, "!I", 2**32 - 1), "register"),
}

HOSTILE = {
    **QPY_HOSTILE,
    "manifest network is a string": (
        lambda b: _edit_manifest(b, lambda m: m.__setitem__("network", "x")),
        "network: Input should be a valid dictionary",
    ),
    "manifest created is a list": (
        lambda b: _edit_manifest(b, lambda m: m.__setitem__("created", [1])),
        "created: Input should be a valid string",
    ),
    "manifest environment is a list": (
        lambda b: _edit_manifest(b, lambda m: m.__setitem__("environment", [])),
        "environment",
    ),
    "manifest size is a string": (
        lambda b: _edit_manifest(b, lambda m: m["files"]["policy.json"].__setitem__("bytes", "9")),
        "bytes: Input should be a valid integer",
    ),
    "unknown manifest key": (
        lambda b: _edit_manifest(b, lambda m: m.__setitem__("run_this", "rm -rf /")),
        "run_this: Extra inputs are not permitted",
    ),
    "planner params 1e300": (
        _edit_json("planner.json", lambda s: s["params"][0].__setitem__(0, 1e300)),
        "less than or equal to 10000",
    ),
    "planner shots 1e12": (
        _edit_json("planner.json", lambda s: s["config"].__setitem__("shots", 10**12)),
        "shots: Input should be less than or equal to 1000000",
    ),
    "policy shots 1e12": (
        _edit_json("policy.json", lambda s: s["quantum"].__setitem__("shots", 10**12)),
        "quantum.shots: Input should be less than or equal to 1000000",
    ),
    "policy safety of the wrong type": (
        _edit_json("policy.json", lambda s: s.__setitem__("safety", "off")),
        "safety: Input should be a valid dictionary",
    ),
    "planner config a list": (
        _edit_json("planner.json", lambda s: s.__setitem__("config", [])),
        "config: Input should be a valid dictionary",
    ),
    "NIR decompression bomb": (_nir_bomb, "decompression bomb"),
    "bundle file is a FIFO": (_fifo_file, "FIFO"),
    "hash mismatch": (_flip_byte, "sha256"),
    "truncated HDF5": (_truncate, "truncated"),
    "pickle renamed to .nir": (_pickle_as("network.nir"), "pickle"),
    "pickle renamed to .json": (_pickle_as("planner.json"), "pickle"),
    "path traversal": (_traversal, "traversal"),
    "wrong network shapes": (_wrong_network, "inputs"),
    "wrong layout": (_wrong_layout, "layout"),
    "unknown format version": (_version, "format version 7"),
    "planner for other agents": (_wrong_agents, "agents"),
    "external link in HDF5": (_hdf5_link, "refused"),
}


@pytest.mark.parametrize("case", sorted(HOSTILE))
def test_hostile_bundles_are_refused(bundle_copy, case):
    FUZZ_CASES["hostile bundles"] += 1
    edit, needle = HOSTILE[case]
    edit(bundle_copy)
    with pytest.raises(FileFormatError, match=needle):
        load_bundle(bundle_copy)


@pytest.mark.parametrize(
    "case", ["manifest network is a string", "NIR decompression bomb", "qpy num_qubits 2^32-1"]
)
def test_cli_refuses_hostile_bundles_of_each_class_with_exit_2(cli, bundle_copy, case):
    FUZZ_CASES["hostile bundles via CLI"] += 1
    edit, needle = HOSTILE[case]
    edit(bundle_copy)
    r = cli(
        "port", "--bundle", str(bundle_copy), "--quantum", "aer-statevector", "--neuro", "torch-lif"
    )
    assert_clean_user_error(r, needle)


def test_cli_refuses_a_hostile_bundle_with_exit_2(cli, bundle_copy):
    _flip_byte(bundle_copy)
    r = cli(
        "port", "--bundle", str(bundle_copy), "--quantum", "aer-statevector", "--neuro", "torch-lif"
    )
    assert_clean_user_error(r, "sha256")


def test_cli_export_explains_its_numbers(cli, trained_run, tmp_path):
    r = cli("export", "--run", str(trained_run), "--out", str(tmp_path / "b"))
    assert r.code == 0, r.stderr
    text = " ".join(r.stdout.split())
    # The README's 41 observations and 24 parameters, and how they become 45 inputs and 34 angles.
    assert f"network {OBS_DIM + 4}-" in text
    assert f"{OBS_DIM + 4} inputs = {OBS_DIM} observation values + 4 features" in text
    assert "planner 6 qubits x 34 gate angles" in text and "24 trainable parameters" in text
    # Output neurons are counted as neurons, with the readout groups they form.
    assert re.search(r"\d+ output LIF neurons \(9 actions x \d+( \+ a value group of \d+)?\)", text)
