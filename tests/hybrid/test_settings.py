"""The hybrid's own settings live in its package and extend the run config's shared tables.

``[quantum]``, ``[neuro]`` and ``[safety]`` are defined in ``qnm_hw.core.config`` by the keys
other algorithms read too, and validated by the models qnm-hw registers for them
(``qnm_hw.hybrid.config``, entry-point group ``qnm_hw.config_sections``).
"""

import tomllib

import pytest

from qnm_hw.core import config as C
from qnm_hw.core.errors import ConfigError
from qnm_hw.hybrid import config as H

SHARED = {
    "quantum": (C.QuantumSection, H.QuantumConfig),
    "neuro": (C.NeuroSection, H.NeuroConfig),
    "safety": (C.SafetySection, H.SafetyConfig),
}


@pytest.mark.parametrize("table", sorted(SHARED))
def test_a_run_config_validates_each_shared_table_with_the_hybrids_model(table):
    base, hybrid = SHARED[table]
    assert C.section_model(table, base) is hybrid
    assert issubclass(hybrid, base)
    loaded = getattr(C.load_config("demo"), table)
    assert type(loaded) is hybrid
    assert type(getattr(C.RunConfig(), table)) is hybrid  # the defaults too
    # The shared model alone knows only the shared keys: a hybrid key is unknown to it.
    hybrid_only = next(k for k in hybrid.model_fields if k not in base.model_fields)
    with pytest.raises(ValueError, match="Extra inputs are not permitted"):
        base.model_validate({hybrid_only: getattr(loaded, hybrid_only)})


def test_a_hybrid_key_is_checked_as_before():
    with pytest.raises(ConfigError, match=r"quantum\.depth: Input should be less than or equal"):
        C.load_config("demo", overrides={"quantum": {"depth": 99}})
    # The union's one-line message follows the registered model's field.
    with pytest.raises(ConfigError, match=r"quantum\.mitigation: must be a list of 'readout'"):
        C.load_config("demo", overrides={"quantum": {"mitigation": "bogus"}})
    with pytest.raises(ConfigError, match=r"neuro\.lr: must be a finite number"):
        C.load_config("demo", overrides={"neuro": {"lr": float("nan"), "population": 0}})


def test_each_table_is_written_in_its_documented_key_order():
    cfg = C.load_config("paper")
    tables = tomllib.loads(cfg.to_toml())
    for table, (_, hybrid) in SHARED.items():
        assert list(tables[table]) == [k for k in hybrid.key_order if k in tables[table]]
    # The shared keys are not a prefix: the order is the table's, not the class hierarchy's.
    assert list(tables["neuro"])[8] == "lr" and "lr" not in C.NeuroSection.model_fields
    assert list(cfg.model_dump()["safety"])[:3] == ["delta", "kl_weight", "lagrangian"]


def test_a_key_order_that_misses_a_field_is_refused_at_class_creation():
    with pytest.raises(TypeError, match="key_order must list each of its fields once"):

        class _Partial(C.QuantumSection):
            key_order = ("backend",)
            depth: int = 2


def test_a_table_with_no_registered_model_says_to_reinstall():
    with pytest.raises(ConfigError, match=r"\[nowhere\] needs one settings model .* reinstall"):
        C.section_model("nowhere", C.QuantumSection)


def test_the_commented_config_documents_shared_and_hybrid_keys():
    docs = C.attribute_docs(H.NeuroConfig)
    assert docs["n_hidden"] == "Hidden LIF neurons."  # from the shared NeuroSection
    assert docs["lr"] == "Adam learning rate."  # the hybrid's own
    text = C.commented_toml(C.load_config("demo"))
    assert "# Hidden LIF neurons.\nn_hidden = " in text
    assert "# Weight lambda of KL(pi_quantum || pi_prior).\nkl_weight = " in text


def test_the_ablations_and_the_safety_off_settings_are_valid_hybrid_settings():
    cfg = C.load_config("demo")
    for name in H.ABLATIONS:
        cfg.updated(H.ablation_overrides([name]))
    off = cfg.updated(H.SAFETY_OFF)
    assert (off.safety.shield, off.safety.fusion, off.quantum.amplitude_masking) == (
        False,
        False,
        False,
    )
    assert set(H.DECISION_ABLATIONS) <= set(H.ABLATIONS)


def test_the_typed_accessors_give_the_hybrids_models_and_refuse_another():
    cfg = C.load_config("demo")
    assert type(H.quantum_of(cfg)) is H.QuantumConfig and H.quantum_of(cfg).depth == 2
    assert type(H.neuro_of(cfg)) is H.NeuroConfig and type(H.safety_of(cfg)) is H.SafetyConfig
    shared_only = cfg.model_copy(update={"quantum": C.QuantumSection()})
    with pytest.raises(TypeError, match=r"\[quantum\] holds a QuantumSection"):
        H.quantum_of(shared_only)
