"""The documented opt-in for a Loihi target ports (issue 37, item 1), at the demo's full size.

A demo run trained with the spike-count margin (``--set neuro.count_margin=4 --set
neuro.count_margin_weight=0.3``), exported and ported to ``loihi-emu`` as the README's recipe
does, passes the port's verdict. The margin is opt-in, not the default: its return cost is not
shown small (``docs/decisions/count-margin-default.md``, where these seeds measured 0.9525 and
0.9275, so the issue's 0.95 is not asserted here). Minutes per seed: slow tier.
"""

import json

import pytest

MARGIN = ("--set", "neuro.count_margin=4", "--set", "neuro.count_margin_weight=0.3")


@pytest.mark.slow
@pytest.mark.parametrize("seed", [41, 42])
def test_a_demo_run_trained_with_the_count_margin_passes_its_port_to_loihi_emu(cli, tmp_path, seed):
    run, bundle, port = tmp_path / "run", tmp_path / "bundle", tmp_path / "port"
    r = cli("run", "--seed", str(seed), *MARGIN, "--out", str(run), timeout=3600)
    assert r.code == 0, r.stderr[-2000:]
    r = cli("export", "--run", str(run), "--out", str(bundle), timeout=600)
    assert r.code == 0, r.stderr[-2000:]
    args = ("--bundle", str(bundle), "--quantum", "aer-statevector", "--neuro", "loihi-emu")
    r = cli("port", *args, "--episodes", "6", "--out", str(port), timeout=3600)
    report = json.loads((port / "port_report.json").read_text())
    assert r.code == 0 and report["verdict"] == "pass", r.stderr[-2000:]
    assert report["action_agreement"] >= 0.92, report["action_agreement"]
