"""bench/fair_untrained.py: the hybrid@untrained control on a real tiny hybrid comparison, and
the analysis's untrained-control families reading it."""

from __future__ import annotations

import csv

import pytest

from bench import fair_analysis as fa
from bench import fair_untrained as fu
from qnm_hw.env.config import TINY_KWARGS
from qnm_hw.evaluation.compare.runner import run_comparison

FAST = {
    "quantum": {"backend": "aer-statevector", "shots": 100},
    "neuro": {"backend": "torch-lif", "n_hidden": 32, "steps_per_decision": 10, "demo_episodes": 0},
    "train": {"batch_size": 16, "eval_every": 1, "eval_episodes": 1},
}


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def hybrid_folder(tmp_path_factory):
    kw = dict(TINY_KWARGS)
    size, n, cycles = kw.pop("size"), kw.pop("n_agents"), kw.pop("max_cycles")
    tiny = {"env": {"size": list(size), "n_agents": n, "max_cycles": cycles, "options": kw}, **FAST}
    folder = tmp_path_factory.mktemp("fair") / "cmp"
    run_comparison(
        ["hybrid"], 2, folder, episodes=2, executor="sequential", overrides=tiny, eval_episodes=2
    )
    return folder


def test_the_control_is_the_seeds_untrained_network_on_the_protocols_episodes(hybrid_folder):
    run = hybrid_folder / "runs" / "hybrid" / "seed-0"
    assert fu.untrained_is_the_seeds_initialisation(run)
    assert fu.evaluate_controls(hybrid_folder, [0, 1], episodes=2) == [0, 1]
    rows, trained = _rows(run / fu.UNTRAINED_FILE), _rows(run / "evaluations" / "protocol.csv")
    assert [r["eval_episode"] for r in rows] == [r["eval_episode"] for r in trained] == ["0", "1"]
    assert all(r["after_episode"] == "0" for r in rows)
    assert {"snd", "spike_entropy", "decided_neuro"} <= set(rows[0])
    assert fu.has_untrained(run, 2) and fu.evaluate_controls(hybrid_folder, [0, 1], 2) == []
    again = fu.evaluate_untrained(run, 2)  # deterministic: the same rows again
    assert [r["return"] for r in _rows(again)] == [r["return"] for r in rows]


def test_the_analysis_compares_the_hybrid_with_its_untrained_control(hybrid_folder, tmp_path):
    res = fa.analyse_protocol([hybrid_folder], out=tmp_path, seeds=[0, 1], untrained=True)
    assert fa.UNTRAINED in res["rows_found"]
    fam = {f["id"]: f for f in res["families"]}
    for family in ("spike-entropy", "who-decided"):
        (t,) = fam[family]["tests"]
        assert (t["a"], t["b"], t["status"], t["n"]) == ("hybrid", fa.UNTRAINED, "tested", 2)
        assert fam[family]["untrained_meets"] is not None
