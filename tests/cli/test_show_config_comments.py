"""``show-config --comments``: every documented key explained above it, the same config."""

import tomllib

from qnm_hw.core.config import RunConfig, attribute_docs, commented_toml, load_config


def test_the_commented_config_loads_back_to_the_same_config():
    cfg = load_config("paper")
    text = commented_toml(cfg)
    assert tomllib.loads(text) == tomllib.loads(cfg.to_toml())
    assert RunConfig.model_validate(tomllib.loads(text)) == cfg


def test_each_documented_key_has_its_docstring_line_above_it():
    text = commented_toml(load_config("demo"))
    lines = text.splitlines()
    at = lines.index("[neuro]")
    lr = next(i for i in range(at, len(lines)) if lines[i].startswith("lr = "))
    assert lines[lr - 1] == "# Adam learning rate."
    assert attribute_docs(RunConfig)["seed"] == "Master seed: environment, networks, sampling."
    documented = sum(ln.startswith("# ") for ln in lines)
    keys = sum(" = " in ln and not ln.startswith("#") for ln in lines)
    assert documented >= keys * 0.8  # nearly every key (env.options and algorithms have none)


def test_the_cli_prints_it(cli):
    r = cli("show-config", "--comments", "--preset", "paper")
    assert r.code == 0 and "# Number of UAVs." in r.stdout
    assert tomllib.loads(r.stdout)["env"]["n_agents"] == 10
