"""bench.seedbatch_bench: its paper settings, and its check that two runs wrote the same."""

from pathlib import Path

from bench import seedbatch_bench as sb


def test_the_paper_preset_cut_to_training_with_one_evaluation_episode(tmp_path):
    c = sb.paper_config("vdn-snn", 3, tmp_path / "r", 2)
    assert (c.algo, c.seed, c.out) == ("vdn-snn", 3, str(tmp_path / "r"))
    assert (c.env.n_agents, c.neuro.backend) == (10, "nengo-cpu")
    assert (c.train.episodes, c.train.eval_every, c.train.eval_episodes) == (2, 2, 1)


def _run(folder: Path, ret: str, wall: str) -> sb.RunConfig:
    folder.mkdir()
    for name in ("metrics.csv", "eval.csv"):
        (folder / name).write_text(
            f"episode,return,episode_time_s,decision_latency_ms\n0,{ret},{wall},{wall}\n"
        )
    return sb.paper_config("vdn-dqn", 0, folder, 1)


def test_runs_are_the_same_when_only_wall_clock_columns_differ(tmp_path):
    a = _run(tmp_path / "a", "1.5", "0.1")
    b = _run(tmp_path / "b", "1.5", "9.9")
    c = _run(tmp_path / "c", "1.25", "0.1")
    assert sb.same_runs([a], [b])
    assert not sb.same_runs([a], [c])
