import math
import tomllib

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from qnm_hw.algorithms.registry import load_algorithm
from qnm_hw.core.config import RunConfig, load_config
from qnm_hw.core.errors import ConfigError
from qnm_hw.runs.driver import preflight


def test_paper_preset_has_every_setting_of_the_paper():
    c = load_config("paper")
    assert c.preset == "paper"
    assert c.env.n_agents == 10 and c.env.size == (40, 40, 10) and c.env.sensor_radius == 3
    assert c.train.episodes == 200 and c.train.batch_size == 32 and c.train.gamma == 0.95
    assert (c.train.epsilon_start, c.train.epsilon_end) == (1.0, 0.05)
    assert c.train.eval_every == 10
    q = c.quantum
    assert (q.backend, q.n_qubits, q.depth, q.shots, q.lr) == ("aer-noisy", 6, 2, 500, 0.01)
    n = c.neuro
    assert (n.backend, n.n_hidden, n.threshold, n.tau_ref, n.tau_syn) == (
        "nengo-cpu",
        128,
        1.0,
        0.002,
        0.01,
    )
    assert n.lr == 0.001 and n.spike_energy_beta == 0.05
    assert c.safety.delta == 0.02 and c.safety.kl_weight == 0.1


def test_demo_preset_is_the_same_stack_but_smaller():
    demo, paper = load_config("demo"), load_config("paper")
    assert demo.quantum.backend == "aer-noisy" and demo.neuro.backend == "nengo-cpu"
    assert (demo.quantum.depth, demo.quantum.shots) == (paper.quantum.depth, paper.quantum.shots)
    assert demo.neuro.n_hidden == paper.neuro.n_hidden
    assert demo.train.episodes < paper.train.episodes
    assert demo.env.n_agents * math.prod(demo.env.size) < paper.env.n_agents * math.prod(
        paper.env.size
    )


def test_default_is_demo():
    assert load_config().preset == "demo"


def test_precedence_preset_then_file_then_flags(tmp_path):
    f = tmp_path / "run.toml"
    f.write_text('preset = "paper"\nseed = 5\n[train]\nepisodes = 7\n')
    c = load_config(config_file=f, overrides={"train": {"episodes": 3}})
    assert c.preset == "paper" and c.seed == 5 and c.train.episodes == 3
    assert c.env.n_agents == 10  # still the paper's


def test_round_trip_through_toml(tmp_path):
    c = load_config("paper", overrides={"quantum": {"mitigation": ["readout", "zne"]}})
    again = RunConfig.model_validate(tomllib.loads(c.to_toml()))
    assert again == c


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("[train]\nepisodez = 3\n", "train.episodez: unknown key"),
        ("[train]\nepisodes = -1\n", "train.episodes"),
        ("[train]\ngamma = nan\n", "train.gamma"),
        ("[env]\nsize = [10, 10]\n", "env.size"),
        ("[quantum]\nmitigation = ['zne', 'magic']\n", "quantum.mitigation"),
        ("[train]\nepisodes = 100000000000000000000\n", "train.episodes"),
        ('algo = "../../etc"\n', "algo"),
        ("seed = 'x'\n", "seed"),
        ("[[[\n", "malformed TOML"),
        ('preset = "huge"\n', "unknown preset"),
        ("[baselines.vdn]\nlr = 0.1\n", "are now [algorithms.NAME]"),
        ("[safety]\nentropy_threshold = 0.9\n", "entropy_threshold was removed: the flat-plan"),
    ],
)
def test_bad_config_is_one_clear_error(tmp_path, text, needle):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_config(config_file=f)
    msg = str(info.value)
    assert needle.lower() in msg.lower() and "\n" not in msg


def test_missing_and_binary_files(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(config_file=tmp_path / "nope.toml")
    f = tmp_path / "bin.toml"
    f.write_bytes(b"\x80\x04\x95pickle")
    with pytest.raises(ConfigError):
        load_config(config_file=f)


_values = st.one_of(
    st.integers(-(2**70), 2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=8),
    st.booleans(),
    st.lists(st.integers(-5, 100), max_size=4),
)


@settings(max_examples=150, deadline=None)
@given(
    section=st.sampled_from(["env", "quantum", "neuro", "train", "safety"]),
    key=st.sampled_from(
        [
            "size",
            "n_agents",
            "shots",
            "depth",
            "lr",
            "episodes",
            "gamma",
            "delta",
            "n_hidden",
            "dt",
            "backend",
            "bogus",
            "mitigation",
            "smoothing",
        ]
    ),
    value=_values,
)
def test_fuzzed_overrides_validate_or_fail_cleanly(section, key, value):
    try:
        c = load_config("demo", overrides={section: {key: value}})
    except ConfigError as err:
        assert "\n" not in str(err)
    else:
        assert isinstance(c, RunConfig)


@pytest.mark.parametrize(
    ("algo", "tables", "needle"),
    [
        ("vdn", {"vdn": {"lr": 0.1, "bogus": 1}}, "[algorithms.vdn]: bogus: unknown key"),
        ("vdn", {"vdn": {"mixing_embed_dim": 8}}, "mixing_embed_dim: unknown key"),  # QMIX's
        ("qmix", {"qmix": {"hidden": 0}}, "[algorithms.qmix]: hidden"),
        ("mappo", {"maddpg": {"tau": 2.0}}, "[algorithms.maddpg]: tau"),  # every table checked
        ("hybrid", {"hybrid": {"lr": 0.1}}, "[algorithms.hybrid]: lr: unknown key"),
        ("vdn", {"vdn-snm": {}}, "unknown algorithm 'vdn-snm'"),
    ],
)
def test_algorithm_settings_are_checked_by_their_own_model(algo, tables, needle):
    cfg = load_config("demo", overrides={"algo": algo, "algorithms": tables})
    with pytest.raises(ConfigError) as info:
        preflight(cfg)
    assert needle.lower() in str(info.value).lower() and "\n" not in str(info.value)


def test_an_algorithm_reads_its_own_table():
    cfg = load_config("demo", overrides={"algo": "qmix", "algorithms": {"qmix": {"hidden": 8}}})
    hp = load_algorithm("qmix").settings(cfg)
    assert hp.hidden == 8 and hp.mixing_embed_dim == 32  # the rest: the algorithm's defaults
    assert type(hp).__name__ == "QMIXConfig"
