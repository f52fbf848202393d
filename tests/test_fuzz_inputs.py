"""Hostile and malformed profiles and configs, fuzzed: a clear error or a valid object, never
anything else (no traceback, no crash inside a library)."""

import math

import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from qnm_hw.core import registry
from qnm_hw.core.config import load_config
from qnm_hw.core.errors import UserError
from tests.conftest import assert_clean_user_error
from tests.fuzz_mutations import FUZZ_CASES

_scalars = st.one_of(
    st.integers(-(2**63), 2**63 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=12),
    st.booleans(),
)
_values = st.recursive(
    _scalars,
    lambda c: st.lists(c, max_size=3) | st.dictionaries(st.text(max_size=6), c, max_size=3),
    max_leaves=6,
)
_option_keys = st.sampled_from(
    [
        "shots",
        "seed",
        "method",
        "device",
        "optimization_level",
        "calibration",
        "accept_stale_calibration",
        "dt",
        "steps_per_decision",
        "target",
        "sampling",
        "max_parallel_threads",
        "bogus",
        "local_fake_backend",
        "mode",
        "inner",
        "fail_rate",
    ]
)


@settings(max_examples=250, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    kind=st.sampled_from(["quantum", "neuromorphic", "photonic", ""]),
    impl=st.sampled_from(["aer", "ibm-runtime", "torch-lif", "nengo", "nengo-loihi", "nope"]),
    options=st.dictionaries(_option_keys, _values, max_size=4),
    extra=st.dictionaries(st.sampled_from(["shots", "name2", "hack"]), _scalars, max_size=1),
)
def test_fuzzed_profiles_resolve_or_fail_cleanly(kind, impl, options, extra):
    FUZZ_CASES["profiles"] += 1
    data = {"name": "fuzz", "kind": kind, "implementation": impl, "options": options, **extra}
    try:
        text = tomli_w.dumps(data)
    except (TypeError, ValueError):
        return  # not representable as TOML at all
    try:
        profile = registry.parse_profile(text, "fuzz.toml")
        registry.resolve(profile)
        registry.availability(profile)
    except UserError as err:
        assert "\n" not in str(err) and str(err)


_sections = st.sampled_from(["env", "quantum", "neuro", "train", "safety", "env.options"])


@settings(max_examples=200, deadline=None)
@given(
    table=st.dictionaries(
        _sections, st.dictionaries(st.text(max_size=10), _values, max_size=3), max_size=3
    )
)
def test_fuzzed_config_tables(table):
    FUZZ_CASES["configs"] += 1
    overrides = {}
    for key, value in table.items():
        if key == "env.options":
            overrides.setdefault("env", {})["options"] = value
        else:
            overrides[key] = value
    try:
        cfg = load_config("demo", overrides=overrides)
    except UserError as err:
        assert "\n" not in str(err)
    else:
        assert all(math.isfinite(x) for x in (cfg.train.gamma, cfg.quantum.lr))


def test_hostile_files_through_the_real_cli(cli, tmp_path):
    cases = {
        "pickle.toml": b"\x80\x04\x95\x1c\x00\x00\x00\x00\x00\x00\x00\x8c\x05posix\x94.",
        "nul.toml": b"seed = 1\x00\x00",
        "deep.toml": b"a = " + b"[" * 2000 + b"]" * 2000,
        "huge_int.toml": b"seed = 99999999999999999999999999999999",
        "nan.toml": b"[train]\ngamma = nan\n",
        "utf16.toml": "seed = 1".encode("utf-16"),
        "traversal.toml": b'out = "../../../../etc"\nalgo = "../x"\n',
        "big.toml": b"# " + b"x" * (2 << 20),
    }
    for name, data in cases.items():
        FUZZ_CASES["hostile files via CLI"] += 1
        f = tmp_path / name
        f.write_bytes(data)
        assert_clean_user_error(cli("show-config", "--config", str(f)))
    profile = tmp_path / "evil.toml"
    profile.write_bytes(
        b'name = "evil"\nkind = "quantum"\nimplementation = "aer"\n[options]\nshots = -5\n'
    )
    assert_clean_user_error(
        cli("run", "--quantum", str(profile), "--out", str(tmp_path / "o")), "shots"
    )
    assert not (tmp_path / "o").exists()
