import pytest

from qnm_hw.core import registry
from qnm_hw.core.errors import BackendUnavailable, ConfigError

SHIPPED = {
    "aer-statevector": "quantum",
    "aer-noisy": "quantum",
    "ibm-runtime": "quantum",
    "torch-lif": "neuromorphic",
    "nengo-cpu": "neuromorphic",
    "loihi-emu": "neuromorphic",
    "loihi": "neuromorphic",
}


def test_every_profile_of_the_design_ships_with_its_kind():
    found = {p.name: p.kind for p in registry.list_profiles()}
    assert found == {**found, **SHIPPED}


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_shipped_profile_resolves_to_its_implementation(name):
    profile = registry.load_profile(name)
    cls, options = registry.resolve(profile)
    assert cls.kind == profile.kind == SHIPPED[name]
    assert isinstance(options, cls.Options)
    avail = registry.availability(profile)
    assert avail.ok or avail.reason  # a "no" always says why


def test_implementations_come_from_entry_points_not_a_list():
    names = registry.implementation_names()
    assert {"aer", "ibm-runtime", "torch-lif", "nengo", "nengo-loihi"} <= set(names)


def test_user_folder_shadows_shipped_and_path_works(tmp_path, monkeypatch):
    prof = tmp_path / "aer-noisy.toml"
    prof.write_text(
        'name = "aer-noisy"\nkind = "quantum"\nimplementation = "aer"\ndescription = "mine"\n'
    )
    monkeypatch.setenv("QNM_HW_BACKENDS_PATH", str(tmp_path))
    assert registry.load_profile("aer-noisy").description == "mine"
    assert registry.load_profile(str(prof)).source == str(prof)


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("name = 'x'\nkind = 'quantum'\n", "implementation"),
        ("name = 'x'\nkind = 'photonic'\nimplementation = 'aer'\n", "kind must be one of"),
        (
            "name = 'x'\nkind = 'quantum'\nimplementation = 'aer'\nshots = 3\n",
            "unknown profile keys",
        ),
        ("name = 'x'\nkind = 'quantum'\nimplementation = 'aer'\noptions = 3\n", "must be a table"),
        ("name = = 'x'\n", "malformed TOML"),
    ],
)
def test_malformed_profiles(tmp_path, text, needle):
    f = tmp_path / "x.toml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=needle):
        registry.load_profile(f)


def test_unknown_name_lists_the_known_ones():
    with pytest.raises(ConfigError, match="aer-noisy") as info:
        registry.load_profile("aer-nosy")
    assert "unknown backend 'aer-nosy'" in str(info.value)


def test_wrong_kind_and_unknown_implementation_and_bad_options(tmp_path):
    with pytest.raises(ConfigError, match="is a neuromorphic backend"):
        registry.create_backend("nengo-cpu", "quantum")
    f = tmp_path / "y.toml"
    f.write_text("name = 'y'\nkind = 'quantum'\nimplementation = 'warp-drive'\n")
    with pytest.raises(ConfigError, match="unknown implementation 'warp-drive'"):
        registry.create_backend(f, "quantum")
    f.write_text("name = 'y'\nkind = 'quantum'\nimplementation = 'aer'\n[options]\nshotz = 5\n")
    with pytest.raises(ConfigError, match="shotz: unknown key"):
        registry.create_backend(f, "quantum")
    f.write_text("name = 'y'\nkind = 'neuromorphic'\nimplementation = 'aer'\n")
    with pytest.raises(ConfigError, match="implementation 'aer' is 'quantum'"):
        registry.create_backend(f, "neuromorphic")


def test_unavailable_backend_is_refused_with_the_reason():
    with pytest.raises(BackendUnavailable, match="NxSDK"):
        registry.create_backend("loihi", "neuromorphic")
