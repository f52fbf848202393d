"""Policy bundles mutated at random (manifest fields, file bytes): loaded or refused cleanly."""

import json
import shutil

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from qnm_hw.core.errors import UserError
from qnm_hw.evaluation.bundle import load_bundle
from tests.fuzz_mutations import FUZZ_CASES, mutated


@settings(
    max_examples=40,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(data=st.data())
def test_mutated_manifests_are_refused_or_harmless(exported, tmp_path_factory, data):
    FUZZ_CASES["bundle manifests"] += 1
    dst = tmp_path_factory.mktemp("b") / "bundle"
    shutil.copytree(exported, dst)
    manifest = json.loads((dst / "manifest.json").read_text())
    (dst / "manifest.json").write_text(json.dumps(data.draw(mutated(manifest)), allow_nan=True))
    try:
        b = load_bundle(dst)
    except UserError as err:
        assert "\n" not in str(err)
    else:
        assert b.spec.n_in > 0


@settings(
    max_examples=40,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(data=st.data())
def test_corrupted_bundle_files_are_refused(exported, tmp_path_factory, data):
    FUZZ_CASES["bundle files"] += 1
    dst = tmp_path_factory.mktemp("b") / "bundle"
    shutil.copytree(exported, dst)
    files = sorted(p for p in dst.iterdir() if p.is_file() and p.name != "manifest.json")
    victim = data.draw(st.sampled_from(files))
    raw = bytearray(victim.read_bytes())
    if data.draw(st.booleans()):
        raw = raw[: data.draw(st.integers(0, max(0, len(raw) - 1)))]  # truncate
    else:
        i = data.draw(st.integers(0, len(raw) - 1))
        raw[i] ^= data.draw(st.integers(1, 255))  # flip bits of one byte
    victim.write_bytes(bytes(raw))
    try:
        load_bundle(dst)
    except UserError as err:  # the hash check refuses every change to a listed file
        assert "\n" not in str(err)
    else:
        raise AssertionError(f"a corrupted {victim.name} was accepted")
