"""The protocol's power calculation (bench/fair_power.py): known answers, and the committed plan."""

import json
import tomllib

import pytest

from bench import fair_power
from qnm_hw.algorithms.registry import load_algorithm
from qnm_hw.core.config import load_config
from qnm_hw.hybrid.config import ablation_overrides


def test_t_power_is_the_level_at_no_effect_and_rises_with_seeds():
    assert fair_power.t_power(10, 1.0, 0.0, 0.05) == pytest.approx(0.05, abs=1e-9)
    powers = [fair_power.t_power(n, 1.0, 1.0, 0.05) for n in (5, 10, 20)]
    assert powers == sorted(powers) and powers[-1] > 0.98


def test_a_textbook_sample_size():
    # Paired t, d = 0.5, two-sided 0.05, 80% power: n = 34 (Cohen 1988, Table 2.4.1).
    assert fair_power.seeds_needed(lambda n: fair_power.t_power(n, 1.0, 0.5, 0.05), 0.8) == 34


def test_the_exact_wilcoxon_floor():
    assert fair_power.wilcoxon_floor(0.0025) == 10  # 2/2^10 = 0.00195 <= 0.0025 < 2/2^9
    n = fair_power.wilcoxon_floor(0.05)
    assert 2 / 2**n <= 0.05 < 2 / 2 ** (n - 1)


def test_tost_power_is_zero_with_no_room_and_rises_with_seeds():
    assert fair_power.tost_power(3, 10.0, 1.0, 0.05) == 0.0
    assert fair_power.tost_power(40, 1.0, 1.0, 0.05) > fair_power.tost_power(20, 1.0, 1.0, 0.05)


def test_the_committed_plan_is_this_scripts_output_and_the_protocol_covers_it():
    protocol = tomllib.loads(fair_power.PROTOCOL.read_text())
    fresh = fair_power.plan(protocol, fair_power.RESULTS.parent.parent)
    committed = json.loads((fair_power.PROTOCOL.parent / "power.json").read_text())
    assert json.loads(json.dumps(fresh)) == committed
    n = protocol["seeds"]["reported_count"]
    short = [t for f in fresh["families"] for t in f["tests"] if t["n"] and t["n"] > n]
    # The tests the .md names as underpowered at the reported count, and only those.
    assert {(t["a"], t["b"], t["metric"]) for t in short} == {
        ("hybrid", "qmix", "return"),
        ("hybrid", "maddpg", "return"),
        ("hybrid", "qmix+shield", "return"),
        ("hybrid", "vdn-snn", "snd"),
    }


def test_reported_and_validation_seeds_are_disjoint():
    seeds = tomllib.loads(fair_power.PROTOCOL.read_text())["seeds"]
    first, count = seeds["reported_first"], seeds["reported_count"]
    assert not set(range(first, first + count)) & set(seeds["validation"])
    assert first > 13  # seeds 0-13 were trained and read before the protocol


def test_every_tuned_row_has_the_same_number_of_configurations():
    tuning = tomllib.loads(fair_power.PROTOCOL.read_text())["tuning"]
    k = tuning["configurations_per_row"]
    assert sorted(tuning["configurations"]) == sorted(tuning["tuned_rows"])
    assert all(len(c) == k for c in tuning["configurations"].values())


def test_the_protocols_control_ablations_exist():
    assert ablation_overrides(["kl"]) == {"safety": {"kl_weight": 0.0}}
    assert ablation_overrides(["demos"]) == {"neuro": {"demo_episodes": 0}}


def test_every_tuning_configuration_is_a_valid_config():
    tuning = tomllib.loads(fair_power.PROTOCOL.read_text())["tuning"]
    for row, configs in tuning["configurations"].items():
        for over in configs:
            cfg = load_config("paper", None, overrides={**over, "algo": row})
            load_algorithm(row).settings(cfg)  # unknown keys or bad values raise
