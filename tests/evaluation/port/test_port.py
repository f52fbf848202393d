"""export -> port onto the runnable backend pairs of a tiny trained run."""

import json
import os
import re
import subprocess

import pytest

from qnm_hw.calibration.networks import network_digest
from qnm_hw.evaluation.bundle import load_bundle, manifest_digest
from qnm_hw.evaluation.port import PortThresholds, port_check, read_validation, remedy
from tests.conftest import assert_clean_user_error
from tests.evaluation.port.conftest import ibm_fake_profile


def test_porting_onto_the_reference_itself_agrees_exactly(bundle_copy, tmp_path):
    r = port_check(bundle_copy, "aer-statevector", "torch-lif", episodes=2, out=tmp_path / "p")
    rep = r.report
    assert r.verdict == "pass" and rep["action_agreement"] == 1.0
    for d in rep["deltas"].values():  # same seeds, same backends: the same episodes
        assert d["delta_mean"] == 0.0 and d["ci95"] == [0.0, 0.0]
    # Sampled plans differ from exact ones only by shot noise here.
    p = rep["plan_agreement"]
    assert p["decisions"] == 2 * 4 * 2  # episodes x re-plans (20 steps / 5) x agents
    assert abs(p["tvd_mean"] - p["shot_noise_tvd_mean"]) < 0.1
    saved = json.loads(r.json_path.read_text())
    assert saved["verdict"] == "pass" and "| action_agreement | 1 |" in r.markdown_path.read_text()
    # The validation record is under --out, about exactly this bundle; the bundle is untouched.
    v = read_validation(tmp_path / "p" / "validation.json")
    assert (v.verdict, v.quantum, v.action_agreement) == ("pass", "aer-statevector", 1.0)
    assert v.manifest_sha256 == manifest_digest(bundle_copy)
    assert len(load_bundle(bundle_copy).manifest["validated_on"]) == 1  # the training evaluation


@pytest.mark.slow
def test_port_onto_noisy_aer_and_the_loihi_emulator(bundle_copy, tmp_path):
    r = port_check(bundle_copy, "aer-noisy", "loihi-emu", episodes=2, out=tmp_path / "p")
    rep = r.report
    # A Nengo-trained network is fine-tuned through the Loihi twin on separate episodes first.
    f = rep["finetune"]
    assert f["through"] == "loihi" and f["calibration_seed"] != rep["seed"] and f["decisions"] > 0
    va = f["validation_agreement"]  # held-out calibration episodes pick the weights
    assert f["validation_decisions"] > 0 and va["fine_tuned"] >= va["untuned"]
    # The chip's refractory period is chosen on the fit decisions among its whole-step roundings.
    rf = f["refractory"]
    assert set(rf["fit_agreement"]) == {"2 ms", "1 ms"}
    assert rf["fit_agreement"][f"{rf['chosen_ms']:g} ms"] == max(rf["fit_agreement"].values())
    assert rf["kept_ms"] in (rf["chosen_ms"], 2.0)
    assert rep["reference"]["neuro"].endswith("(nengo-lif)")
    assert 0.0 <= rep["action_agreement"] <= 1.0
    assert rep["plan_agreement"]["tvd_mean"] > 0
    assert 7 not in rep["compiled"]["target"]["layout"]  # the calibrated bad qubit
    assert rep["mitigation"]["target"].startswith("auto")
    ok = rep["checks"]["action_agreement"]["ok"] and rep["checks"]["violation_rate_increase"]["ok"]
    assert r.verdict == ("pass" if ok else "fail")
    for side in ("reference", "target"):
        assert rep["performance"][side]["energy_per_decision_j"] > 0


def test_port_onto_ibm_runtime_local_testing_mode(bundle_copy, tmp_path):
    r = port_check(
        bundle_copy, str(ibm_fake_profile(tmp_path)), "nengo-cpu", episodes=2, out=tmp_path / "p"
    )
    rep = r.report
    assert rep["target"]["quantum"] == "ibm-fake"
    assert "without mitigation" in rep["mitigation"]["target"]  # auto: no record for it
    assert len(rep["compiled"]["target"]["layout"]) == 6
    assert rep["plan_agreement"]["decisions"] == 16
    assert rep["action_agreement"] == 1.0  # nengo-cpu = torch-lif step for step


def test_thresholds_decide_the_verdict(bundle_copy, tmp_path):
    strict = PortThresholds(min_action_agreement=1.0, max_plan_tvd=0.0)
    r = port_check(
        bundle_copy,
        "aer-statevector",
        "torch-lif",
        episodes=1,
        out=tmp_path / "p",
        thresholds=strict,
    )
    assert r.verdict == "fail" and r.report["checks"]["plan_tvd"]["ok"] is False
    assert read_validation(tmp_path / "p" / "validation.json").verdict == "fail"


def test_cli_port_out_that_is_a_file_exits_2(cli, bundle_copy, tmp_path):
    (tmp_path / "afile").write_text("mine\n")
    for out in ("afile", "afile/report"):
        args = ("--quantum", "aer-statevector", "--neuro", "torch-lif", "--episodes", "1")
        r = cli("port", "--bundle", str(bundle_copy), *args, "--out", out, cwd=tmp_path)
        assert_clean_user_error(r, "report folder", "is a file")
    assert (tmp_path / "afile").read_text() == "mine\n"
    assert not (bundle_copy / "ports").exists()


def test_cli_port_to_loihi_stops_with_nxsdk_and_writes_the_rest(cli, bundle_copy, tmp_path):
    out = tmp_path / "loihi"
    r = cli(
        "port",
        "--bundle",
        str(bundle_copy),
        "--quantum",
        "aer-statevector",
        "--neuro",
        "loihi",
        "--episodes",
        "1",
        "--out",
        str(out),
    )
    assert r.code == 2 and "Traceback" not in r.stderr
    # Progress lines first (stderr is a pipe here), then the one-line reason.
    assert re.search(r"^reference episodes: episode 1/1 .*ETA", r.stderr, re.M), r.stderr
    assert re.search(r"^target episodes: episode 1/1 .*ETA", r.stderr, re.M), r.stderr
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("qnm-hw: error:") and "NxSDK" in last and "incomplete" in last
    rep = json.loads((out / "port_report.json").read_text())
    assert rep["verdict"] == "incomplete" and rep["action_agreement"] is None
    assert rep["plan_agreement"]["decisions"] > 0 and rep["deltas"]["return"]
    # The episodes ran with the reference network in the neuromorphic half: nothing of the
    # target's behaviour or spiking cost was measured, so none of it is reported as a number.
    viol = rep["checks"]["violation_rate_increase"]
    assert viol["value"] is None and viol["ok"] is None
    for d in rep["deltas"].values():
        assert d["target_mean"] is None and d["delta_mean"] is None and d["ci95"] == [None, None]
    target = rep["performance"]["target"]
    assert target["neuro_latency_ms"] is None and target["energy_per_decision_j"] is None
    assert target["decision_latency_ms"] is None
    assert target["quantum_latency_ms"] > 0  # the quantum target ran
    md = (out / "port_report.md").read_text()
    assert "Not measured" in md and "+0 [" not in md and "| n/a | n/a | [n/a, n/a] |" in md
    assert re.search(r"violation_rate_increase[│ ]+n/a[│ ]+\S+[│ ]+n/a", r.stdout), r.stdout
    assert "planner runs every 5 steps" in md


def test_cli_port_fail_exits_3_and_names_the_remedy(cli, bundle_copy, tmp_path):
    """Only --neuro given: the quantum half stays on the bundle's own (aer-statevector)."""
    r = cli(
        "port",
        "--bundle",
        str(bundle_copy),
        "--neuro",
        "torch-lif",
        "--episodes",
        "1",
        "--out",
        str(tmp_path / "p"),
        "--max-plan-tvd",
        "0",
    )
    assert r.code == 3, r.stderr
    assert "verdict: fail" in r.stdout and "plan_tvd" in r.stderr and "Traceback" not in r.stderr
    assert "to try: calibrate the quantum target (qnm-hw calibrate --quantum aer-statevector" in (
        r.stderr
    )
    rep = json.loads((tmp_path / "p" / "port_report.json").read_text())
    assert rep["target"]["quantum"] == "aer-statevector"


@pytest.mark.parametrize("check", ["action_agreement", "plan_tvd", "violation_rate_increase"])
def test_every_check_has_a_remedy_naming_its_target(check):
    text = remedy(check, "aer-noisy", "loihi-emu", "B")
    assert text and ("loihi-emu" in text or "aer-noisy" in text or "episodes" in text)
    if check == "action_agreement":
        assert "count_margin = 4" in text and "calibrate --neuro loihi-emu --bundle B" in text


def test_cli_port_needs_a_target(cli, bundle_copy):
    assert_clean_user_error(cli("port", "--bundle", str(bundle_copy)), "needs a target")


PAIRS = [
    (q, n) for q in ("aer-statevector", "aer-noisy", "ibm-fake") for n in ("torch-lif", "nengo-cpu")
]
# A loihi-emu port fine-tunes the network through the twin first (~20 s each here): one runs by
# default (test_port_onto_noisy_aer_and_the_loihi_emulator), the other two are slow.
PAIRS += [
    pytest.param(q, "loihi-emu", marks=pytest.mark.slow) for q in ("aer-statevector", "ibm-fake")
]


@pytest.mark.parametrize(("quantum", "neuro"), PAIRS)
def test_every_runnable_pair(bundle_copy, tmp_path, quantum, neuro):
    q = str(ibm_fake_profile(tmp_path)) if quantum == "ibm-fake" else quantum
    r = port_check(bundle_copy, q, neuro, episodes=2, out=tmp_path / "p")
    assert r.verdict in ("pass", "fail") and not r.unavailable
    assert 0.0 <= r.report["action_agreement"] <= 1.0
    v = read_validation(tmp_path / "p" / "validation.json")
    assert v.neuro == neuro and v.verdict == r.verdict


def test_a_read_only_bundle_ports_and_is_never_written(cli, bundle_copy, tmp_path):
    if os.geteuid() != 0:
        pytest.skip("a read-only bind mount needs root (root ignores file modes)")
    ro = tmp_path / "ro"
    ro.mkdir()
    if subprocess.run(["mount", "--bind", str(bundle_copy), str(ro)]).returncode != 0:
        pytest.skip("cannot bind-mount here")
    try:
        if subprocess.run(["mount", "-o", "remount,bind,ro", str(ro)]).returncode != 0:
            pytest.skip("cannot remount read-only here")
        before = {p.name: p.read_bytes() for p in bundle_copy.iterdir()}
        args = ("--quantum", "aer-statevector", "--neuro", "torch-lif", "--episodes", "1")
        inside = cli("port", "--bundle", str(bundle_copy), *args, "--out", str(bundle_copy / "p"))
        errors = [ln for ln in inside.stderr.splitlines() if ln.startswith("qnm-hw:")]
        assert inside.code == 2 and len(errors) == 1, inside.stderr
        assert "inside the bundle" in errors[0] and "never writes into its input" in errors[0]
        r = cli("port", "--bundle", str(ro), *args, "--out", str(tmp_path / "p"))
        assert r.code == 0, r.stderr
        assert read_validation(tmp_path / "p" / "validation.json").verdict == "pass"
        assert {p.name: p.read_bytes() for p in bundle_copy.iterdir()} == before
    finally:
        subprocess.run(["umount", "-l", str(ro)], check=False)


def test_cli_calibrates_for_a_bundles_network(cli, bundle_copy, tmp_path):
    """--bundle: the record is of the bundle's network, on inputs the workload records."""
    from tests.cli.matrix import tiny_job

    out = tmp_path / "r.json"
    job = tiny_job("timing", tmp_path)
    r = cli(
        "calibrate",
        "--neuro",
        "torch-lif",
        "--job",
        str(job),
        "--bundle",
        str(bundle_copy),
        "--out",
        str(out),
    )
    assert r.code == 0, r.stderr
    timed = json.loads(out.read_text())["jobs"]["timing"]["results"]["network"]
    assert timed["sha256"] == network_digest(load_bundle(bundle_copy).spec)
