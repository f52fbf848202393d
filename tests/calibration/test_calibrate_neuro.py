"""Neuromorphic calibration: quantization for the Loihi emulator, timing, and the NxSDK stop."""

import numpy as np
import pytest

from qnm_hw.calibration import run_calibration
from qnm_hw.core.errors import BackendUnavailable, ConfigError
from qnm_hw.hardware.neuromorphic import NetworkSpec, load_backend
from qnm_hw.hardware.records import read_record, shipped_records_dir
from qnm_hw.hybrid.workload import recorded_inputs
from qnm_hw.spiking.guard import guard_for
from tests.calibration.conftest import write_job, write_profile


@pytest.fixture(scope="module")
def small():
    inputs = recorded_inputs(
        {"size": [12, 12, 5], "n_agents": 2, "max_cycles": 10, "episodes": 1, "max_rows": 40}
    )
    return NetworkSpec.random(
        inputs.shape[1], 24, 9, seed=3, steps=10, guard=guard_for(inputs.shape[1], 9)
    ), inputs


def test_quantization_picks_the_best_grid_point_and_the_emulator_loads_it(small, tmp_path):
    spec, x = small
    job = write_job(
        tmp_path,
        "quantization",
        reference="nengo-cpu",
        batch=20,
        hidden_factors=[0.5, 1.0, 2.0],
        guard_factors=[1.0],
    )
    out = tmp_path / "q.json"
    done = run_calibration("loihi-emu", "neuromorphic", str(job), out, network=spec, inputs=x)
    rec = done.record
    grid = rec.jobs.quantization.raw["grid"]
    best = max(g["agreement"] for g in grid)
    res = rec.jobs.quantization.results
    assert res["agreement"] == best and 0.0 <= best <= 1.0
    assert rec.scale_factors == res["scale_factors"]
    assert not done.next_runs_use_it  # --out elsewhere: runs use it only when named
    # The emulator runner built from a profile naming the record uses those factors.
    prof = write_profile(
        tmp_path,
        "loihi-emu",
        "neuromorphic",
        "nengo-loihi",
        target="sim",
        input_mode="bias",
        calibration=str(out),
    )
    plain = load_backend("loihi-emu").build(spec, 2)
    tuned = load_backend(prof).build(spec, 2)
    f = res["scale_factors"]["hidden"]
    plain_h = plain.mapping.layer_scales(plain.spec)["hidden"]
    assert np.allclose(
        tuned.mapping.layer_scales(tuned.spec)["hidden"], np.maximum(plain_h * f, 1.001)
    )
    plain.close()
    tuned.close()


def test_timing_job_reports_latency_and_modelled_energy(small, tmp_path):
    spec, x = small
    job = write_job(tmp_path, "timing", n_agents=2, decisions=5)
    rec = run_calibration(
        "torch-lif", "neuromorphic", str(job), tmp_path / "t.json", network=spec, inputs=x
    ).record
    res = read_record(tmp_path / "t.json").jobs.timing.results
    assert res["latency_ms_median"] > 0 and res["latency_ms_p90"] >= res["latency_ms_median"]
    assert res["energy_j_per_decision_loihi_model"] > 0
    assert res["energy_j_per_decision_cpu_dense_model"] > 0
    assert rec.kind == "neuromorphic"


def test_quantization_is_for_loihi_profiles_and_loihi_needs_nxsdk(small, tmp_path):
    spec, x = small
    with pytest.raises(ConfigError, match="nengo-loihi profiles"):
        run_calibration(
            "torch-lif", "neuromorphic", "quantization", tmp_path / "a.json", network=spec, inputs=x
        )
    with pytest.raises(BackendUnavailable, match="NxSDK"):
        run_calibration("loihi", "neuromorphic", "all", tmp_path / "b.json")


def test_shipped_loihi_emu_record_is_fresh():
    be = load_backend("loihi-emu")
    shipped = shipped_records_dir() / "loihi-emu.json"
    rec = read_record(shipped)
    assert be.mapped_options().scale_factors == rec.scale_factors
    assert be.calibration.path == str(shipped) and be.calibration.origin == "profile"
    assert set(rec.jobs.names()) == {"quantization", "timing"}
