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
