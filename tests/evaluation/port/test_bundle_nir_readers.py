"""Other NIR readers decide as the exported policy does, on the run's own observations.

A real (tiny) run trains, ``qnm-hw export`` writes its bundle, and a reader that knows nothing of
qnm-hw runs ``network.nir``: the project's graph-only nirtorch reader
(:mod:`qnm_hw.testing.nir_reader`) on the standard file, and snnTorch, Norse, Rockpool and
Sinabs, each with its own NIR import in its own environment (``make nir-readers``; slow, and
skipped where that environment is missing), on the flavour written for it. The observations are
the recorded evaluation trace (``trace.npz``: observations and the chosen plans' features); the
reference is the bundle's network on the backend it was trained on.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from qnm_hw.core.config import load_config
from qnm_hw.core.errors import UserError
from qnm_hw.evaluation.bundle import export_bundle, load_bundle
from qnm_hw.hardware.neuromorphic import load_backend
from qnm_hw.hybrid.plans import plan_features
from qnm_hw.testing.nir_readers import READERS, reader_decisions, reader_python, readers_dir
from tests.conftest import assert_clean_user_error, run_cli
from tests.runs.conftest import write_tiny

pytest.importorskip("nirtorch")
from qnm_hw.testing.nir_reader import nirtorch_decisions  # noqa: E402

_RUNS: dict[str, Path] = {}


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """``trained(profile)``: a tiny hybrid run on that neuromorphic profile (one per profile)."""
    from qnm_hw.runs import driver as runs

    def make(profile: str) -> Path:
        if profile not in _RUNS:
            folder = tmp_path_factory.mktemp(f"run-{profile}")
            cfg = load_config(
                config_file=write_tiny(folder / "tiny.toml", neuro=profile, episodes=2),
                overrides={"out": str(folder / "run")},
            )
            _RUNS[profile] = Path(runs.train(cfg))
        return _RUNS[profile]

    return make


def _observations(run: Path) -> np.ndarray:
    """The run's recorded evaluation inputs: observations and the chosen plans' features."""
    t = np.load(run / "trace.npz")
    obs = t["obs"].reshape(-1, t["obs"].shape[-1])
    return np.concatenate([obs, plan_features(t["z"].reshape(-1))], axis=1).astype(np.float32)


def _policy_decisions(bundle: Path, x: np.ndarray) -> np.ndarray:
    b = load_bundle(bundle)
    with load_backend(b.config.neuro.backend).build(b.spec, len(x)) as runner:
        return runner.decide(x).actions


def test_graph_only_reader_decides_as_the_policy_on_an_exported_bundle(trained, tmp_path):
    """Population 8 + value group: argmax over Output is the decision (the readout node)."""
    run = trained("nir-cubalif")
    bundle = export_bundle(run, tmp_path / "bundle")
    spec = load_bundle(bundle).spec
    assert (spec.population, spec.value_group, spec.n_out) == (8, True, 80)
    x = _observations(run)
    ours = _policy_decisions(bundle, x)
    theirs = nirtorch_decisions(bundle / "network.nir", x, spec.steps)
    agreement = np.mean(theirs == ours)
    assert agreement >= 0.98, (theirs, ours)
    # The file without the readout node: the graph-only argmax is over 80 neurons, not groups.
    old = export_bundle(run, tmp_path / "neurons", "neurons")
    assert np.mean(nirtorch_decisions(old / "network.nir", x, spec.steps) == ours) < agreement


def test_export_flavour_is_validated_before_anything_is_written(trained_run, tmp_path):
    bogus = run_cli("export", "--run", str(trained_run), "--out", str(tmp_path / "a"),
                    "--flavour", "bogus")  # fmt: skip
    assert_clean_user_error(bogus, "unknown NIR flavour 'bogus'", "standard")
    # A reader flavour for a network of other dynamics (torch-lif trains Nengo's LIF).
    with pytest.raises(UserError, match="--neuro nir-portable.*'nengo-lif'"):
        export_bundle(trained_run, tmp_path / "b", "rockpool")
    assert not list(tmp_path.iterdir())


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(READERS))
def test_outside_reader_reproduces_the_exported_policy(name, trained, tmp_path):
    reader = READERS[name]
    if reader_python(name) is None:
        pytest.skip(f"no {name} environment under {readers_dir()} (make nir-readers)")
    run = trained(reader.profile)
    out = tmp_path / "bundle"
    result = run_cli("export", "--run", str(run), "--out", str(out), "--flavour", reader.flavour)
    assert result.code == 0, result.stderr
    assert f"NIR flavour {reader.flavour}, for {reader.library}" in result.stdout
    x = _observations(run)
    ours = _policy_decisions(out, x)
    theirs = reader_decisions(name, out / "network.nir", x)
    assert len(theirs) == len(x) >= 40
    assert np.mean(theirs == ours) >= 0.98, (name, theirs, ours)
