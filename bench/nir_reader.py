"""Do other NIR readers make the same decisions? Our backend vs nirtorch reading the graph alone.

For a bundle and the recorded evaluation trace of its run (``trace.npz``: observations and
plans of held-out episodes), the network's decisions on ``nir-cubalif`` (or the profile the
bundle was trained on) against :func:`qnm_hw.testing.nir_reader.nirtorch_decisions`, which reads
``network.nir`` with ``nir.read``, drops our metadata and integrates NIR's equations itself.

Run: ``.venv/bin/python -m bench.nir_reader BUNDLE RUN_DIR``
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from qnm_hw.evaluation.bundle import load_bundle
from qnm_hw.hardware.neuromorphic import load_backend
from qnm_hw.hybrid.plans import plan_features
from qnm_hw.testing.nir_reader import nirtorch_decisions


def main(bundle_dir: str, run_dir: str) -> dict:
    bundle = load_bundle(bundle_dir)
    trace = np.load(Path(run_dir) / "trace.npz")
    obs = trace["obs"].reshape(-1, trace["obs"].shape[-1])
    x = np.concatenate([obs, plan_features(trace["z"].reshape(-1))], axis=1).astype(np.float32)
    trained_on = str(bundle.config.neuro.backend)
    with load_backend(trained_on).build(bundle.spec, len(x)) as runner:
        ours = runner.decide(x).actions
    theirs = nirtorch_decisions(Path(bundle_dir) / "network.nir", x, bundle.spec.steps)
    out = {
        "bundle": str(bundle_dir),
        "dynamics": bundle.spec.dynamics,
        "ours": trained_on,
        "decisions": int(len(x)),
        "argmax_agreement": float(np.mean(ours == theirs)),
    }
    print(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main(*sys.argv[1:3])
