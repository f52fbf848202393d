"""Do snnTorch, Norse, Rockpool and Sinabs decide as an exported policy does?

For a trained run, each reader's NIR flavour is exported (``qnm-hw export --flavour READER``)
and run with that reader's own NIR import in its own environment (``make nir-readers``) on the
run's recorded evaluation observations (``trace.npz``: observations and the chosen plans'
features); the reference is the bundle's network on the backend it was trained on. A run of
``--neuro nir-portable`` is the one Rockpool and Sinabs integrate, ``nir-portable-zero`` the one
Norse and snnTorch do; every reader is measured on either (docs/nir-readers.md).

Run: ``.venv/bin/python -m bench.nir_readers RUN_DIR [NAME]`` (writes
``bench/results/nir_readers/NAME.json``, NAME defaulting to the run's neuromorphic profile).
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

import numpy as np

from bench.common import RESULTS, machine, measured
from qnm_hw.core.atomic import write_json_atomic
from qnm_hw.evaluation.bundle import export_bundle, load_bundle
from qnm_hw.hardware.neuromorphic import load_backend
from qnm_hw.hybrid.plans import plan_features
from qnm_hw.testing.nir_readers import READERS, reader_decisions, reader_python


def observations(run_dir: Path) -> np.ndarray:
    """The run's recorded evaluation inputs: observations and the chosen plans' features."""
    t = np.load(run_dir / "trace.npz")
    obs = t["obs"].reshape(-1, t["obs"].shape[-1])
    return np.concatenate([obs, plan_features(t["z"].reshape(-1))], axis=1).astype(np.float32)


def measure(run_dir: Path, name: str, tmp: Path) -> dict:
    """One reader on the run: agreement with the policy's own decisions."""
    reader = READERS[name]
    bundle = export_bundle(run_dir, tmp / name, reader.flavour)
    b, x = load_bundle(bundle), observations(run_dir)
    with load_backend(b.config.neuro.backend).build(b.spec, len(x)) as runner:
        ours = runner.decide(x).actions
    theirs = reader_decisions(name, bundle / "network.nir", x)
    return {
        "reader": reader.library,
        "flavour": reader.flavour,
        "trained_on": str(b.config.neuro.backend),
        "dynamics": b.spec.dynamics,
        "reproduces_this_profile": reader.profile == b.spec.dynamics,
        "decisions": int(len(x)),
        "agreement": float(np.mean(theirs == ours)),
        "command": f"qnm-hw export --run RUN --out B --flavour {reader.flavour}; "
        f"python qnm_hw/testing/nir_readers_decide.py {name} B/network.nir OBS.npy OUT.npy",
    }


def main(run_dir: str, name: str | None = None) -> dict:
    run = Path(run_dir)
    rows = []
    with tempfile.TemporaryDirectory(prefix="nir-readers-") as tmp:
        for reader in sorted(READERS):
            if reader_python(reader) is None:
                print(f"{reader}: no environment (make nir-readers); skipped")
                continue
            rows.append(measure(run, reader, Path(tmp)))
            print(json.dumps(rows[-1]))
    stem = name or (rows[0]["trained_on"] if rows else "none")
    out = {"run": str(run), "machine": machine(), "measured": measured(), "rows": rows}
    (RESULTS / "nir_readers").mkdir(parents=True, exist_ok=True)
    write_json_atomic(RESULTS / "nir_readers" / f"{stem}.json", out)
    return out


if __name__ == "__main__":
    main(*sys.argv[1:3])
