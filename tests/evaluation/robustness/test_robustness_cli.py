"""``qnm-hw robustness`` end to end on tiny runs: what each perturbation changes, and only that."""

from __future__ import annotations

import json

import pytest

from qnm_hw.algorithms.registry import algorithm_names
from qnm_hw.core.config import load_config
from qnm_hw.runs.driver import train
from tests.conftest import assert_clean_user_error
from tests.runs.conftest import write_tiny

#: One sweep of each target: observations (noise at 0 and above, dropout), an attack,
#: transitions, and both hardware kinds.
SPECS = [
    "obs-noise:0,0.2",
    "obs-dropout:0.5",
    "adversarial:0.1",
    "actuator-noise:0.5",
    "quantum-outage:3",
    "weight-noise:0.2",
]


def _tiny_run(folder, algo: str, quantum: str = "aer-statevector") -> str:
    cfg = write_tiny(folder / f"{algo}.toml", quantum=quantum, episodes=1)
    config = load_config(
        config_file=cfg,
        overrides={
            "algo": algo,
            "out": str(folder / f"run-{algo}"),
            "env": {"max_cycles": 10},
            "neuro": {"demo_episodes": 0, "pretrain_updates": 0},
        },
    )
    return str(train(config))


def _robustness(cli, run: str, out, specs, episodes: int = 2) -> dict:
    args = ["robustness", "--run", run, "--episodes", str(episodes), "--out", str(out)]
    result = cli(*args, *(f"--perturb={s}" for s in specs))
    assert result.code == 0, result.stderr[-3000:]
    for name in ("robustness.json", "robustness.md", "robustness.png"):
        assert (out / name).is_file(), name
    return json.loads((out / "robustness.json").read_text())


def _conditions(saved: dict) -> dict[str, dict]:
    return {c["label"]: c for sw in saved["sweeps"] for c in sw["conditions"]}


@pytest.fixture(scope="module")
def qmix(tmp_path_factory, cli):
    folder = tmp_path_factory.mktemp("robust-qmix")
    run = _tiny_run(folder, "qmix")
    return run, folder, _robustness(cli, run, folder / "out", SPECS)


@pytest.fixture(scope="module")
def cli():
    from tests.conftest import run_cli

    return run_cli


def test_each_perturbation_changes_what_it_should_and_nothing_else(qmix):
    _, _, saved = qmix
    nominal, cond = saved["nominal"]["episodes"], _conditions(saved)
    # strength 0: the nominal episodes, number for number
    assert cond["obs-noise:0"]["episodes"] == nominal
    # the observation perturbations change decisions: the policy deviates
    assert cond["obs-noise:0.2"]["summary"]["policy_deviation"]["mean"] > 0
    assert cond["adversarial:0.1"]["summary"]["policy_deviation"]["mean"] > 0
    # actuator noise changes the executed moves, not the policy: on the same states the
    # nominal twin decides exactly as the policy does
    slipped = cond["actuator-noise:0.5"]["episodes"]
    assert all(e["actuator_slips"] > 0 and e["policy_deviation"] == 0 for e in slipped)
    assert all(e["actuator_slips"] == 0 for e in cond["obs-noise:0.2"]["episodes"])
    # the hardware kinds have nothing to act on in a dense baseline
    for label in ("quantum-outage:3", "weight-noise:0.2"):
        assert cond[label]["status"] == "not applicable" and "uses no" in cond[label]["reason"]
    summary = cond["adversarial:0.1"]["summary"]
    assert set(summary) >= {"return", "return_drop", "violation_rate_increase", "coverage"}
    assert summary["return_drop"]["ci"][0] <= summary["return_drop"]["mean"]


def test_results_repeat_for_the_same_seed_and_change_with_another(qmix, cli):
    run, folder, saved = qmix
    specs = ["obs-noise:0.2", "adversarial:0.1", "actuator-noise:0.5"]
    again = _robustness(cli, run, folder / "again", specs)
    other = _robustness(cli, run, folder / "other", [f"{s}:seed=1" for s in specs])
    first = _conditions(saved)
    for label, c in _conditions(again).items():
        assert c["episodes"] == first[label]["episodes"], label
    changed = _conditions(other)
    assert changed["obs-noise:0.2:seed=1"]["episodes"] != first["obs-noise:0.2"]["episodes"]
    assert (
        changed["actuator-noise:0.5:seed=1"]["episodes"] != first["actuator-noise:0.5"]["episodes"]
    )
    md = (folder / "out" / "robustness.md").read_text()
    assert "| obs-noise:0.2 |" in md and "not applicable: qmix uses no quantum backend" in md


@pytest.mark.parametrize(
    "spec, needle",
    [
        ("bogus:0.1", "unknown perturbation kind"),
        ("obs-noise:-0.5", "greater than or equal to 0"),
        ("obs-noise:nan", "finite"),
        ("obs-stale:0.5", "whole number"),
    ],
)
def test_bad_specs_exit_2_with_one_line_before_anything_runs(cli, tmp_path, spec, needle):
    result = cli("robustness", "--run", str(tmp_path / "no-run"), f"--perturb={spec}")
    assert_clean_user_error(result, needle)
    assert not (tmp_path / "no-run").exists()


@pytest.mark.slow
@pytest.mark.parametrize("algo", algorithm_names())
def test_robustness_runs_on_every_registered_algorithm(cli, tmp_path, algo):
    run = _tiny_run(tmp_path, algo)
    saved = _robustness(cli, run, tmp_path / "out", SPECS, episodes=1)
    status = {label: c["status"] for label, c in _conditions(saved).items()}
    kinds = saved["backends"]
    assert kinds == {"quantum": "aer-statevector", "neuro": "torch-lif"}
    assert status["obs-noise:0.2"] == status["actuator-noise:0.5"] == "ok"
    scored = algo != "random"
    assert status["adversarial:0.1"] == ("ok" if scored else "not available")
    quantum, neuro = algo == "hybrid", algo in ("hybrid", "vdn-snn")
    assert status["quantum-outage:3"] == ("ok" if quantum else "not applicable")
    assert status["weight-noise:0.2"] == ("ok" if neuro else "not applicable")


@pytest.mark.slow
def test_the_hybrids_quantum_noise_goes_through_a_drifted_device(cli, tmp_path):
    run = _tiny_run(tmp_path, "hybrid", quantum="aer-noisy")
    specs = ["quantum-noise:5", "readout-drift:0.2", "quantum-outage:3:period=4"]
    saved = _robustness(cli, run, tmp_path / "out", specs, episodes=1)
    cond = _conditions(saved)
    assert {c["status"] for c in cond.values()} == {"ok"}
    outage = cond["quantum-outage:3:period=4"]["episodes"][0]
    assert outage["quantum_failovers"] > saved["nominal"]["episodes"][0]["quantum_failovers"]


def _failovers(episodes: list[dict]) -> list[float]:
    return [e["neuro_failovers"] for e in episodes]


def test_an_evaluation_time_ablation_removes_the_layer_from_nominal_and_twin(cli, tmp_path):
    """``--ablate fusion``: the same checkpoint, no undecided-network failover anywhere."""
    run = _tiny_run(tmp_path, "hybrid")
    spec = ["--perturb=quantum-outage:3"]
    args = ["robustness", "--run", run, "--episodes", "2"]
    assert cli(*args, "--out", str(tmp_path / "whole"), *spec).code == 0
    assert cli(*args, "--out", str(tmp_path / "abl"), *spec, "--ablate=fusion").code == 0
    whole, abl = (
        json.loads((tmp_path / f / "robustness.json").read_text()) for f in ("whole", "abl")
    )
    assert whole["ablate"] == [] and abl["ablate"] == ["fusion"]
    # The untrained tiny network leaves agents undecided: with fusion the prior takes over
    # (a failover); without it the network's own argmax acts, nominal and perturbed alike.
    assert sum(_failovers(whole["nominal"]["episodes"])) > 0
    assert sum(_failovers(abl["nominal"]["episodes"])) == 0
    outage = _conditions(abl)["quantum-outage:3"]
    assert sum(_failovers(outage["episodes"])) == 0
    # A failed backend call still falls back to the prior's plans: that failover stays.
    assert sum(e["quantum_failovers"] for e in outage["episodes"]) > 0


@pytest.mark.parametrize(
    "ablate, algo, needle",
    [
        ("kl", "hybrid", "changes what is trained"),
        ("bogus", "hybrid", "unknown ablation 'bogus'"),
        ("fusion", "qmix", "removes layers of the hybrid's decision"),
    ],
)
def test_a_bad_ablation_exits_2_with_one_line_and_writes_nothing(
    cli, tmp_path, qmix, ablate, algo, needle
):
    run = qmix[0] if algo == "qmix" else str(tmp_path / "no-run")
    out = tmp_path / "rob"
    result = cli("robustness", "--run", run, "--out", str(out), f"--ablate={ablate}")
    assert_clean_user_error(result, needle)
    assert not out.exists()
