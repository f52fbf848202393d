"""The plugin templates in examples/plugins pass the conformance kit and work in-process.

A backend class is usable without packaging: as an object (``load_backend(cls_or_instance)``),
or registered under a name in this process (``register_implementation`` +
``register_profile``), after which a run config names it like any shipped profile.
"""

from __future__ import annotations

import importlib.util
import tomllib

import pytest

from qnm_hw.core import registry
from qnm_hw.core.config import load_config
from qnm_hw.core.errors import ConfigError
from qnm_hw.hardware import neuromorphic, quantum
from qnm_hw.runs.driver import train
from qnm_hw.testing.conformance import check_neuromorphic_backend, check_quantum_backend
from tests.conftest import ROOT

PLUGINS = ROOT / "examples" / "plugins"


def template(module: str, cls: str) -> type:
    spec = importlib.util.spec_from_file_location(module, PLUGINS / f"{module}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return getattr(mod, cls)


@pytest.fixture(scope="module")
def sampler():
    return template("sampler_backend", "SamplerBackend")


@pytest.fixture(scope="module")
def cubalif():
    return template("numpy_cubalif", "NumpyCubaLIFBackend")


@pytest.fixture
def clean_registry(monkeypatch):
    """Registrations of one test only (they are process-wide by design)."""
    monkeypatch.setattr(registry, "_LOCAL_IMPLEMENTATIONS", {})
    monkeypatch.setattr(registry, "_LOCAL_PROFILES", {})
    registry.load_implementation.cache_clear()
    yield
    registry.load_implementation.cache_clear()


def test_the_quantum_template_passes_the_conformance_kit_as_a_class(sampler):
    backend = quantum.load_backend(sampler)
    assert backend.truth.ideal and backend.name == "samplerbackend"
    check_quantum_backend(backend)


def test_the_neuromorphic_template_passes_the_conformance_kit_as_an_instance(cubalif):
    backend = neuromorphic.load_backend(cubalif)
    assert neuromorphic.load_backend(backend) is backend
    check_neuromorphic_backend(backend)


def test_registered_templates_train_and_evaluate_a_run_in_process(
    sampler, cubalif, clean_registry, tmp_path
):
    registry.register_implementation("statevector-sampler", sampler)
    registry.register_implementation("numpy-cubalif", cubalif)
    registry.register_profile("my-sampler", "statevector-sampler", {"shots": 200})
    registry.register_profile("my-chip", "numpy-cubalif", description="NumPy CubaLIF")
    assert {"my-sampler", "my-chip"} <= {p.name for p in registry.list_profiles()}
    cfg = load_config(
        "demo",
        overrides={
            "out": str(tmp_path / "run"),
            "env": {"n_agents": 2, "size": [12, 12, 5], "max_cycles": 8},
            "train": {"episodes": 1, "eval_every": 1, "eval_episodes": 1, "batch_size": 8},
            "quantum": {"backend": "my-sampler", "mitigation": []},
            "neuro": {
                "backend": "my-chip",
                "n_hidden": 16,
                "steps_per_decision": 5,
                "demo_episodes": 0,
                "pretrain_updates": 0,
            },
        },
    )
    run = train(cfg)
    saved = tomllib.loads((run / "config.toml").read_text())
    assert (saved["quantum"]["backend"], saved["neuro"]["backend"]) == ("my-sampler", "my-chip")
    assert (run / "eval.csv").read_text().count("\n") >= 2  # header + the evaluation


@pytest.mark.parametrize(
    ("register", "needle"),
    [
        (lambda c: registry.register_implementation("aer", c), "taken"),
        (lambda c: registry.register_implementation("x", dict), "subclass"),
        (lambda c: registry.register_profile("torch-lif", "numpy-cubalif"), "already exists"),
        (lambda c: registry.register_profile("p", "numpy-cubalif", {"shots": 5}), "unknown key"),
        (lambda c: registry.register_profile("p", "no-such-impl"), "unknown implementation"),
        (lambda c: quantum.load_backend(c), "not a quantum backend"),
    ],
)
def test_in_process_registration_refuses_what_it_cannot_honour(
    cubalif, clean_registry, register, needle
):
    registry.register_implementation("numpy-cubalif", cubalif)
    with pytest.raises(ConfigError, match=needle):
        register(cubalif)


def test_the_templates_readme_blocks_run_as_they_are():
    import re
    import subprocess
    import sys

    text = (PLUGINS / "README.md").read_text(encoding="utf-8")
    code = "\n".join(re.findall(r"```python\n(.*?)```", text, flags=re.S))
    proc = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
