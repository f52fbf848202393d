"""Every shipped backend that runs here passes its seam's conformance checks."""

import pytest

from qnm_hw.core import registry
from qnm_hw.testing.conformance import check_neuromorphic_backend, check_quantum_backend


def _skip_unavailable(name: str) -> None:
    """A profile that cannot run here shows as skipped, with its reason, instead of vanishing."""
    avail = registry.availability(registry.load_profile(name))
    if not avail.ok:
        pytest.skip(f"{name}: {avail.reason}")


# ibm-local is the ibm-runtime implementation on a 133-qubit fake device (~40 s here): the
# default suite checks that implementation on a 7-qubit one below, and ibm-local runs as slow.
@pytest.mark.parametrize(
    "name",
    [
        pytest.param(p.name, marks=pytest.mark.slow) if p.name == "ibm-local" else p.name
        for p in registry.list_profiles()
        if p.kind == "quantum" and p.name != "ibm-runtime"
    ],
)
def test_quantum_backend_conforms(name):
    _skip_unavailable(name)
    check_quantum_backend(name)


def test_ibm_runtime_local_mode_conforms(tmp_path):
    prof = tmp_path / "ibm-fake.toml"
    prof.write_text(
        'name = "ibm-fake"\nkind = "quantum"\nimplementation = "ibm-runtime"\n'
        '[options]\nlocal_fake_backend = "FakeNairobiV2"\nmode = "job"\nseed = 3\n'
    )
    check_quantum_backend(str(prof), noisy=True)


@pytest.mark.parametrize(
    "name", [p.name for p in registry.list_profiles() if p.kind == "neuromorphic"]
)
def test_neuromorphic_backend_conforms(name):
    _skip_unavailable(name)
    check_neuromorphic_backend(name)
