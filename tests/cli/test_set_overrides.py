"""``--set SECTION.KEY=VALUE`` overrides any config key, at every depth, with the same checks."""

import tomllib

import pytest

from qnm_hw.core.config import dotted_overrides
from qnm_hw.core.errors import ConfigError
from tests.conftest import assert_clean_user_error


@pytest.mark.parametrize(
    ("pairs", "table"),
    [
        (["neuro.lr=0.003"], {"neuro": {"lr": 0.003}}),
        (["env.options.tree_density=0.05"], {"env": {"options": {"tree_density": 0.05}}}),
        (["seed=7", "train.episodes=3"], {"seed": 7, "train": {"episodes": 3}}),
        (["quantum.backend=aer-statevector"], {"quantum": {"backend": "aer-statevector"}}),
        (['quantum.mitigation=["readout"]'], {"quantum": {"mitigation": ["readout"]}}),
        (["safety.shield=false", "safety.shield=true"], {"safety": {"shield": True}}),
    ],
)
def test_pairs_become_a_nested_table_of_toml_values(pairs, table):
    assert dotted_overrides(pairs) == table


@pytest.mark.parametrize("pair", ["neuro.lr", "=3", "neuro..lr=1", ".lr=1"])
def test_a_malformed_pair_is_refused(pair):
    with pytest.raises(ConfigError, match="SECTION.KEY=VALUE"):
        dotted_overrides([pair])


def test_show_config_applies_set_below_the_named_flags(cli):
    r = cli(
        "show-config",
        *("--set", "neuro.lr=0.003", "--set", "env.options.tree_density=0.05"),
        *("--set", "neuro.backend=nengo-cpu", "--neuro", "torch-lif"),
    )
    assert r.code == 0, r.stderr
    cfg = tomllib.loads(r.stdout)
    assert cfg["neuro"]["lr"] == 0.003 and cfg["env"]["options"]["tree_density"] == 0.05
    assert cfg["neuro"]["backend"] == "torch-lif"  # the named flag wins


@pytest.mark.parametrize(
    ("value", "needle"),
    [("neuro.lrr=1", "neuro.lrr"), ("neuro.lr=nan", "neuro.lr"), ("train.episodes=-1", "episodes")],
)
def test_set_values_get_the_config_checks(cli, value, needle):
    assert_clean_user_error(cli("show-config", "--set", value), needle)


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (("--quantum", "no-such"), "unknown backend"),
        (("--quantum", "torch-lif"), "quantum backend"),
    ],
)
def test_show_config_refuses_a_backend_that_does_not_exist_or_is_of_the_other_kind(
    cli, args, needle
):
    assert_clean_user_error(cli("show-config", *args), needle)


def test_show_config_prints_a_valid_config_whose_backend_cannot_run_here(cli):
    assert cli("show-config", "--neuro", "loihi").code == 0  # NxSDK missing: still a config


def test_compare_says_which_reference_rows_it_adds(cli, tmp_path):
    r = cli(
        "compare",
        "--algos",
        "random",
        "--seeds",
        "1",
        "--config",
        str(_tiny(tmp_path)),
        "--episodes",
        "1",
        "--eval-episodes",
        "1",
        "--executor",
        "sequential",
        "--out",
        str(tmp_path / "cmp"),
    )
    assert r.code == 0, r.stderr
    note = [ln for ln in (r.stdout + r.stderr).splitlines() if ln.startswith("note: compare adds")]
    assert note and "prior" in note[0] and "random," not in note[0]


def _tiny(tmp_path):
    from tests.runs.conftest import write_tiny

    return write_tiny(tmp_path / "tiny.toml", episodes=1)
