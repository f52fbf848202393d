"""A default training ports to the Loihi emulator (issue 37, item 1), at the demo's full size.

The demo preset, the default, trains with the spike-count margin; a run of it, exported and
ported to ``loihi-emu`` as the README's recipe does, must pass with held-out agreement of at
least 0.95. Seeds 41 and 42 were used by nothing before this test. Minutes per seed: slow tier.
"""

import json

import pytest


@pytest.mark.slow
@pytest.mark.parametrize("seed", [41, 42])
def test_a_default_demo_run_ports_to_the_loihi_emulator(cli, tmp_path, seed):
    run, bundle, port = tmp_path / "run", tmp_path / "bundle", tmp_path / "port"
    r = cli("run", "--seed", str(seed), "--out", str(run), timeout=3600)
    assert r.code == 0, r.stderr[-2000:]
    r = cli("export", "--run", str(run), "--out", str(bundle), timeout=600)
    assert r.code == 0, r.stderr[-2000:]
    args = ("--bundle", str(bundle), "--quantum", "aer-statevector", "--neuro", "loihi-emu")
    r = cli("port", *args, "--episodes", "6", "--out", str(port), timeout=3600)
    report = json.loads((port / "port_report.json").read_text())
    assert report["action_agreement"] >= 0.95, report["action_agreement"]
    assert r.code == 0 and report["verdict"] == "pass", r.stderr[-2000:]
