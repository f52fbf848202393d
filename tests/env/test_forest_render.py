"""The rgb_array top view and the PNG figures (trajectories, coverage heatmap)."""

from __future__ import annotations

import numpy as np
import pytest

from qnm_hw.core.errors import ValidationError
from qnm_hw.env.forest_uav_v0 import Scenario, parallel_env, raw_env
from qnm_hw.env.plotting import plot_coverage_heatmap, plot_trajectories
from qnm_hw.env.render import AGENT_COLOURS, NOFLY, OBSTACLE

PNG = b"\x89PNG\r\n\x1a\n"


def test_rgb_array_shape_and_what_it_shows():
    env = raw_env.from_scenario(
        Scenario(
            size=(12, 10, 6),
            agents=[(2, 3, 3), (7, 7, 3)],
            nofly=[(9, 11, 0, 2)],
            obstacles=[((5, 5, 3), "y+")],
        ),
        render_mode="rgb_array",
    )
    env.reset(seed=0)
    img = env.render()
    assert img.shape == (10 * 8, 12 * 8, 3) and img.dtype == np.uint8

    def cell(x, y):  # the centre pixel of ground cell (x, y); north (y+) is up
        return img[(10 - 1 - y) * 8 + 4, x * 8 + 4].tolist()

    assert cell(2, 3) == AGENT_COLOURS[0].tolist()
    assert cell(7, 7) == AGENT_COLOURS[1].tolist()
    assert cell(5, 5) == OBSTACLE.tolist()
    assert cell(10, 0) == NOFLY.tolist()
    before = cell(4, 4)
    env.step({"uav_0": 0, "uav_1": 0})  # uav_0 covers (1..3, 2..4)
    img = env.render()
    assert cell(1, 2) != before  # covered ground is drawn lighter


def test_render_default_env_every_step():
    env = parallel_env(render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(3):
        env.step({a: 1 for a in env.agents})
        assert env.render().shape == (320, 320, 3)


def test_plots_write_png_files(tmp_path):
    env = parallel_env()
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(50):
        env.step_array(rng.integers(0, 9, size=10))
    traj = env.trajectory()
    assert traj.shape == (51, 10, 3)
    counts = env.footprint_counts
    assert counts.shape == (40, 40) and counts.sum() > 0
    # The heatmap shows what coverage counts: a cell with a footprint count is a covered cell.
    assert np.array_equal(counts > 0, env.covered)
    p1 = plot_trajectories(traj, env, tmp_path / "fig" / "trajectories.png")
    p2 = plot_coverage_heatmap(counts, env.world, tmp_path / "heat.png")
    for p in (p1, p2):
        data = p.read_bytes()
        assert data.startswith(PNG) and len(data) > 10_000
    names = ["fig", "heat.pdf", "heat.png", "trajectories.pdf", "trajectories.png"]
    assert sorted(x.name for x in tmp_path.rglob("*")) == names


def test_footprint_counts_count_the_cells_each_covering_step_held():
    env = raw_env.from_scenario(Scenario(size=(12, 12, 6), agents=[(5, 5, 3)]))
    env.reset(seed=0)
    env.step({"uav_0": 0})  # hover at (5, 5): the 3x3 cells around it (footprint radius 1)
    env.step({"uav_0": 1})  # x+ to (6, 5): the 3x3 around that
    counts = env.footprint_counts
    expected = np.zeros((12, 12), dtype=int)
    expected[4:7, 4:7] += 1
    expected[5:8, 4:7] += 1
    assert np.array_equal(counts, expected)
    assert np.array_equal(counts > 0, env.covered)


def test_plot_input_errors(tmp_path):
    env = parallel_env()
    with pytest.raises(ValidationError, match="reset"):
        plot_trajectories(np.zeros((2, 10, 3)), env, tmp_path / "a.png")
    env.reset(seed=0)
    with pytest.raises(ValidationError, match=r"\[T, n_agents, 3\]"):
        plot_trajectories(np.zeros((2, 10)), env, tmp_path / "a.png")
    with pytest.raises(ValidationError, match="NaN"):
        plot_trajectories(np.full((2, 10, 3), np.nan), env, tmp_path / "a.png")
    with pytest.raises(ValidationError, match=r"\(40, 40\)"):
        plot_coverage_heatmap(np.zeros((10, 10)), env, tmp_path / "b.png")
    with pytest.raises(ValidationError, match=">= 0"):
        plot_coverage_heatmap(-np.ones((40, 40)), env, tmp_path / "b.png")
    assert not list(tmp_path.iterdir())
