"""The reliability families (protocol revision 5) judged from robustness evaluations."""

from __future__ import annotations

import json

import pytest

from bench import reliability_claims as rc
from bench.fair_analysis import load_protocol
from qnm_hw.core.config import load_config
from qnm_hw.runs.driver import train
from tests.runs.conftest import write_tiny

PROTOCOL, _ = load_protocol()
CONDITIONS = PROTOCOL["reliability"]["conditions"]
EPISODES = PROTOCOL["eval_episodes"]
SEEDS = list(range(8))  # 8 paired seeds: the exact Wilcoxon's smallest p, 2/256, passes Holm


def _evaluation(nominal: tuple[float, float], perturbed: dict[str, tuple[float, float]]) -> dict:
    """A robustness.json of one (return, violation rate) per condition, one episode each."""

    def rows(ret: float, vio: float) -> list[dict]:
        return [{"return": ret, "violation_rate": vio, "policy_deviation": 0.1}]

    return {
        "specs": CONDITIONS,
        "episodes": EPISODES,
        "ablate": [],
        "nominal": {"episodes": rows(*nominal)},
        "sweeps": [
            {"label": c, "conditions": [{"label": c, "status": "ok", "episodes": rows(*v)}]}
            for c, v in perturbed.items()
        ],
    }


def _write(folder, row: str, seed: int, saved: dict) -> None:
    trained, ablate = rc.source(row)
    target = rc.evaluation_dir(folder / "runs" / trained / f"seed-{seed}", ablate)
    target.mkdir(parents=True)
    (target / "robustness.json").write_text(json.dumps({**saved, "ablate": list(ablate)}))


def _folder(tmp_path, drops: dict[str, float], vios: dict[str, float]):
    """Every needed row at SEEDS: return 100 - drop (+ seed jitter), violation rate as given."""
    for row in rc.needed_rows([f for f in PROTOCOL["family"] if f["id"] in rc_ids()]):
        for k in SEEDS:
            jitter = 0.01 * k  # differences stay one-signed, never zero
            perturbed = {
                c: (100.0 - drops[row] - jitter, vios[row] + jitter / 100) for c in CONDITIONS
            }
            _write(tmp_path, row, k, _evaluation((100.0, vios[row] / 2), perturbed))
    return tmp_path


def rc_ids() -> set[str]:
    return {f["id"] for f in PROTOCOL["family"] if "reliability_claims" in f.get("judged_by", "")}


def _verdicts(tmp_path, folder) -> dict[str, dict]:
    res = rc.analyse(folder, out=tmp_path / "out", seeds=SEEDS)
    assert (tmp_path / "out" / "reliability.md").is_file()
    return {f["id"]: f for f in res["families"]}


ROWS = ("hybrid", "mappo", "maddpg", "mappo+shield", "vdn-snn", "vdn-dqn", "hybrid@no-fusion")


def test_the_four_families_are_the_protocols_and_this_script_judges_them():
    assert rc_ids() == {
        "reliability-safety",
        "reliability-snn-vs-dqn",
        "graceful-degradation",
        "learning-curves",
    }
    assert set(rc.needed_rows([f for f in PROTOCOL["family"] if f["id"] in rc_ids()])) == set(ROWS)


def test_known_differences_give_the_rules_verdicts(tmp_path):
    # The hybrid violates less than MAPPO and MADDPG, but no less than shielded MAPPO; the SNN
    # drops less than its dense twin; the hybrid drops less than without fusion.
    drops = dict.fromkeys(ROWS, 5.0) | {"vdn-dqn": 9.0, "hybrid@no-fusion": 12.0}
    vios = dict.fromkeys(ROWS, 0.05) | {"hybrid": 0.01, "mappo+shield": 0.01}
    v = _verdicts(tmp_path, _folder(tmp_path / "cmp", drops, vios))
    assert v["reliability-safety"]["verdict"] == "supported (the shield any policy can wear)"
    assert len(v["reliability-safety"]["tests"]) == 4  # 2 comparisons x 2 conditions
    assert v["reliability-snn-vs-dqn"]["verdict"] == "supported"
    assert "unequal nominal" not in v["reliability-snn-vs-dqn"]["why"]  # nominal returns equal
    assert v["graceful-degradation"]["verdict"] == "supported"
    assert len(v["graceful-degradation"]["tests"]) == 4
    t = v["graceful-degradation"]["tests"][0]
    assert t["mean_a"] == pytest.approx(5.0 + 0.035) and t["mean_diff"] == pytest.approx(-7.0)


def test_rows_split_over_comparison_folders_read_as_one_folder(tmp_path):
    # The protocol's reported runs come in several compare folders (one per family of rows):
    # each row is read from the first folder that holds it, as fair_analysis reads them.
    drops = dict.fromkeys(ROWS, 5.0) | {"vdn-dqn": 9.0, "hybrid@no-fusion": 12.0}
    vios = dict.fromkeys(ROWS, 0.05) | {"hybrid": 0.01, "mappo+shield": 0.01}
    one = _verdicts(tmp_path / "one", _folder(tmp_path / "cmp", drops, vios))
    moved = {"mappo": "b", "mappo+shield": "b", "vdn-snn": "c", "vdn-dqn": "c"}
    for row, name in moved.items():
        (tmp_path / name / "runs").mkdir(parents=True, exist_ok=True)
        (tmp_path / "cmp" / "runs" / row).rename(tmp_path / name / "runs" / row)
    folders = [tmp_path / "cmp", tmp_path / "b", tmp_path / "c"]
    res = rc.analyse(folders, out=tmp_path / "split", seeds=SEEDS)
    split = {f["id"]: f for f in res["families"]}
    assert {k: f["verdict"] for k, f in split.items()} == {k: f["verdict"] for k, f in one.items()}
    assert split["reliability-safety"]["tests"] == one["reliability-safety"]["tests"]
    assert rc.run_dir(folders, "vdn-dqn", 0) == tmp_path / "c" / "runs" / "vdn-dqn" / "seed-0"
    # A missing row leaves its family without values, as with one folder.
    gone = rc.analyse([tmp_path / "cmp", tmp_path / "b"], out=tmp_path / "gone", seeds=SEEDS)
    verdicts = {f["id"]: f["verdict"] for f in gone["families"]}
    assert verdicts["reliability-snn-vs-dqn"] != one["reliability-snn-vs-dqn"]["verdict"]


def test_reversed_differences_refute_and_the_shield_control_credits_the_hybrid(tmp_path):
    drops = dict.fromkeys(ROWS, 5.0) | {"vdn-snn": 9.0, "hybrid": 12.0}
    vios = dict.fromkeys(ROWS, 0.05) | {"hybrid": 0.01}
    v = _verdicts(tmp_path, _folder(tmp_path / "cmp", drops, vios))
    assert v["reliability-safety"]["verdict"] == "supported"  # lower than mappo+shield too
    assert v["reliability-snn-vs-dqn"]["verdict"] == "refuted"
    assert v["graceful-degradation"]["verdict"] == "refuted"


def test_missing_rows_leave_their_families_inconclusive_naming_them(tmp_path):
    folder = tmp_path / "cmp"
    for k in SEEDS:
        _write(
            folder, "hybrid", k, _evaluation((100.0, 0.0), dict.fromkeys(CONDITIONS, (90.0, 0.0)))
        )
    v = _verdicts(tmp_path, folder)
    assert v["graceful-degradation"]["verdict"] == "inconclusive"
    assert "hybrid@no-fusion" in v["graceful-degradation"]["why"]


def test_an_evaluation_of_other_conditions_is_not_read(tmp_path):
    saved = _evaluation((100.0, 0.0), dict.fromkeys(CONDITIONS, (90.0, 0.0)))
    _write(tmp_path, "hybrid", 0, {**saved, "specs": ["obs-noise:0.3"]})
    folder = rc.evaluation_dir(tmp_path / "runs" / "hybrid" / "seed-0", ())
    assert rc.saved_evaluation(folder, CONDITIONS, EPISODES, ()) is None


def test_evaluate_runs_robustness_and_the_no_fusion_control_on_a_finished_run(tmp_path):
    """A real tiny hybrid run: both evaluations written once, then kept (resumable)."""
    cfg = write_tiny(tmp_path / "tiny.toml", episodes=1)
    run = tmp_path / "cmp" / "runs" / "hybrid" / "seed-0"
    config = load_config(
        config_file=cfg,
        overrides={"out": str(run), "env": {"max_cycles": 10}, "neuro": {"demo_episodes": 0}},
    )
    train(config)
    conditions = ["obs-noise:0.1", "neuron-dropout:0.3"]
    rows = ["hybrid", "hybrid@no-fusion"]
    written = rc.evaluate_missing(tmp_path / "cmp", rows, [0], conditions, 1)
    assert written == [str(rc.evaluation_dir(run, ())), str(rc.evaluation_dir(run, ("fusion",)))]
    assert rc.saved_evaluation(rc.evaluation_dir(run, ("fusion",)), conditions, 1, ("fusion",))
    assert rc.evaluate_missing(tmp_path / "cmp", rows, [0], conditions, 1) == []
    values = rc.read_values(tmp_path / "cmp", rows, [0], conditions, 1)
    assert set(values) == set(rows) and "return_drop@neuron-dropout:0.3" in values["hybrid"]


def _curve_run(run_dir, returns: list[float], every: int = 10) -> None:
    """A finished run's metrics.csv and eval.csv: one greedy point per ``every`` episodes."""
    run_dir.mkdir(parents=True)
    episodes = every * len(returns)
    metrics = ["episode,return", *(f"{e},0" for e in range(episodes))]
    (run_dir / "metrics.csv").write_text("\n".join(metrics) + "\n")
    rows = ["after_episode,eval_episode,return"]
    for i, r in enumerate(returns):
        rows += [f"{every * (i + 1)},{j},{r + (j - 0.5) * 0.1}" for j in range(2)]
    (run_dir / "eval.csv").write_text("\n".join(rows) + "\n")


def test_the_learning_curve_family_reads_speed_and_late_variance_off_the_curves(tmp_path):
    # 20 points (episodes 10-200): the dense twin reaches 0.9 x final at episode 30 and then
    # wobbles; the spiking one reaches it at episode 80 and holds still.
    folder = tmp_path / "cmp"
    for k in SEEDS:
        dqn = [30.0, 60.0, 95.0] + [100.0 + (10.0 + k) * (-1) ** i for i in range(17)]
        snn = (
            [10.0 * i for i in range(1, 8)]
            + [95.0]
            + [100.0 + 0.01 * k * (-1) ** i for i in range(12)]
        )
        _curve_run(folder / "runs" / "vdn-dqn" / f"seed-{k}", dqn)
        _curve_run(folder / "runs" / "vdn-snn" / f"seed-{k}", snn)
    fam = _verdicts(tmp_path, folder)["learning-curves"]
    speed, steady = fam["tests"]
    assert speed["mean_a"] == 30.0 and speed["mean_b"] == 80.0  # episodes, known
    assert steady["mean_a"] > 100 and steady["mean_b"] < 0.01
    assert fam["verdict"] == "supported", fam["why"]


def test_a_folder_that_is_no_comparison_exits_2_and_writes_nothing(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        rc.main([str(tmp_path / "nothing"), "--out", str(tmp_path / "out")])
    assert e.value.code == 2 and "is not a comparison folder" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
