"""bench.speedup_bench: the pinned configs of its sides."""

import argparse

from bench import speedup_bench as sb
from qnm_hw.core.config import load_config


def _config(tmp_path, text: str):
    path = tmp_path / "pin.toml"
    path.write_text(text)
    return load_config(config_file=path)


def test_the_floor_side_is_the_paper_preset_without_dqn_updates(tmp_path):
    learning = _config(tmp_path, sb.PIN)
    floor = _config(tmp_path, sb.PIN + sb.NO_LEARNING)
    assert (learning.train.eval_every, learning.train.eval_episodes) == (10, 1)
    assert learning.train.updates_per_step == 1 and learning.neuro.pretrain_updates == 1000
    assert floor.train.updates_per_step == 0 and floor.neuro.pretrain_updates == 0
    # Nothing else differs: the rollout, the planner's training and evaluation stay as timed.
    a, b = learning.model_dump(), floor.model_dump()
    del a["train"]["updates_per_step"], b["train"]["updates_per_step"]
    del a["neuro"]["pretrain_updates"], b["neuro"]["pretrain_updates"]
    assert a == b


def test_rows_give_the_floor_its_own_ratio_against_the_old_commit():
    args = argparse.Namespace(episodes=200)
    walls = {"old": [300.0], "new": [200.0], "floor": [100.0]}
    cpus = {"old": [600.0], "new": [150.0], "floor": [120.0]}
    rows = {r["case"]: r["ratio"] for r in sb._rows(args, walls, cpus)}
    case = "paper preset, 200 episodes (aer-noisy + nengo-cpu)"
    assert rows == {
        f"{case}, wall": 1.5,
        f"{case}, CPU time": 4.0,
        f"{case}, wall, no DQN updates (the floor)": 3.0,
        f"{case}, CPU time, no DQN updates (the floor)": 5.0,
    }
