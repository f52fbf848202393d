"""The neuromorphic jobs calibrate for the network a run would train, built in one place."""

from __future__ import annotations

import json

import numpy as np
import pytest

from qnm_hw.calibration import run_calibration
from qnm_hw.calibration.networks import network_digest
from qnm_hw.core.config import load_config
from qnm_hw.core.errors import ValidationError
from qnm_hw.hybrid.algorithm import learner_config
from qnm_hw.hybrid.workload import PriorRollouts
from qnm_hw.runs.driver import env_spec, make_algorithm, make_env
from qnm_hw.spiking.learner import initial_network
from tests.calibration.conftest import write_job
from tests.conftest import assert_clean_user_error

TINY = {
    "env": {"size": [12, 12, 5], "n_agents": 2, "max_cycles": 6},
    "quantum": {"backend": "aer-statevector", "shots": 50},
    "neuro": {"backend": "torch-lif", "n_hidden": 24, "steps_per_decision": 6},
    "seed": 5,
}


def _config(**neuro):
    return load_config("demo", None, {**TINY, "neuro": {**TINY["neuro"], **neuro}})


def _spec_of(cfg):
    env = make_env(cfg)
    try:
        return env_spec(env)
    finally:
        env.close()


@pytest.mark.parametrize("neuro", [{}, {"population": 1, "dueling": False}])
def test_the_workload_network_is_the_one_the_hybrid_starts_training_from(neuro):
    cfg = _config(**neuro)
    spec = _spec_of(cfg)
    hybrid = make_algorithm(cfg, spec)
    try:
        trained_from = hybrid.dqn.q.to_spec()
    finally:
        hybrid.close()
    calibrated_for = PriorRollouts(learner_config(cfg, spec)).network({})
    assert network_digest(calibrated_for) == network_digest(trained_from)
    assert calibrated_for.n_out == trained_from.n_out and calibrated_for.n_guard > 0
    np.testing.assert_array_equal(calibrated_for.guard.w_out, trained_from.guard.w_out)


def test_a_jobs_network_settings_override_only_what_they_name():
    cfg = _config()
    learner = learner_config(cfg, _spec_of(cfg))
    base = PriorRollouts(learner).network({})
    other = PriorRollouts(learner).network({"n_hidden": 40, "seed": None})
    assert (base.n_hidden, other.n_hidden) == (24, 40)
    assert other.steps == base.steps == 6 and other.n_out == base.n_out


def test_the_workload_refuses_a_learner_of_another_input_width():
    cfg = _config()
    learner = learner_config(cfg, _spec_of(cfg))
    with pytest.raises(ValidationError, match="45 inputs"):
        PriorRollouts(type(learner)(**{**learner.__dict__, "n_in": 7}))


def test_a_record_names_the_network_it_timed(tmp_path):
    cfg = _config()
    workload = PriorRollouts(learner_config(cfg, _spec_of(cfg)))
    job = write_job(tmp_path, "timing", n_agents=2, decisions=3)
    rec = run_calibration(
        "torch-lif", "neuromorphic", str(job), tmp_path / "t.json", workload=workload
    ).record
    timed = rec.jobs.timing.results["network"]
    assert timed["sha256"] == network_digest(initial_network(workload.learner))
    assert json.loads((tmp_path / "t.json").read_text())["jobs"]["timing"]["results"]["network"]


def test_all_runs_the_jobs_that_apply_to_the_profile(tmp_path):
    cfg = _config()
    workload = PriorRollouts(learner_config(cfg, _spec_of(cfg)))
    rec = run_calibration(
        "torch-lif", "neuromorphic", "all", tmp_path / "a.json", workload=workload
    ).record
    assert rec.jobs.names() == ["timing"]  # quantization fits the Loihi mapping only


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (("--quantum", "aer-statevector", "--preset", "demo"), "--preset"),
        (("--quantum", "aer-statevector", "--seed", "3"), "--seed"),
        (("--neuro", "torch-lif", "--bundle", "B", "--preset", "paper"), "drop --preset"),
    ],
)
def test_run_config_flags_belong_to_neuromorphic_jobs(cli, tmp_path, args, needle):
    assert_clean_user_error(cli("calibrate", *args, "--out", str(tmp_path / "r.json")), needle)
    assert not (tmp_path / "r.json").exists()
