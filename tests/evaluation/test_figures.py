"""Figures fit for a paper: PNG at 300 dpi with a PDF beside it, integer episode ticks.

Every figure goes through :func:`qnm_hw.core.figures.save_figure_files`; the report's
training and evaluation figures are drawn here from a run directory's CSV files as a run
writes them, and the comparison figure from a committed comparison.
"""

import json
import struct
from pathlib import Path

import numpy as np
import pytest

from qnm_hw.core.config import load_config
from qnm_hw.core.errors import ValidationError
from qnm_hw.core.figures import PNG_DPI, save_figure_files
from qnm_hw.evaluation import plots
from qnm_hw.evaluation.compare.figure import comparison_figure, tick_label
from qnm_hw.evaluation.report import make_figures

ROOT = Path(__file__).resolve().parents[2]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def png_dpi(path: Path) -> float:
    """The resolution a PNG declares (its pHYs chunk, pixels per metre), in dots per inch."""
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC, path
    at = 8
    while at < len(data):
        length, kind = struct.unpack(">I4s", data[at : at + 8])
        if kind == b"pHYs":
            x, y, unit = struct.unpack(">IIB", data[at + 8 : at + 17])
            assert unit == 1 and x == y  # metres, square pixels
            return x * 0.0254
        at += 12 + length
    raise AssertionError(f"{path} declares no resolution")


def assert_both_formats(png: Path) -> None:
    assert round(png_dpi(png)) == PNG_DPI, png
    assert png.with_suffix(".pdf").read_bytes()[:5] == b"%PDF-", png


def test_a_figure_is_written_as_a_300_dpi_png_and_a_reproducible_pdf(tmp_path):
    fig = plots.line_figure(np.arange(1, 4), {"a": np.ones(3)}, title="t", ylabel="y")
    first = save_figure_files(fig, tmp_path / "f.png")
    pdf = (tmp_path / "f.pdf").read_bytes()
    save_figure_files(fig, tmp_path / "f.png")
    assert first == tmp_path / "f.png"
    assert_both_formats(first)
    assert (tmp_path / "f.pdf").read_bytes() == pdf  # no creation date: same data, same bytes


def test_both_files_are_cropped_as_savefig_tight_crops_and_the_layout_engine_stays(tmp_path):
    """One layout and one crop for both files: the tight crop savefig finds, within a pixel."""
    fig = plots.line_figure(np.arange(1, 31), {"a": np.arange(30.0)}, title="t", ylabel="y")
    engine = fig.get_layout_engine()
    png = save_figure_files(fig, tmp_path / "f.png")
    assert fig.get_layout_engine() is engine  # constrained layout, back after the saves
    fig.savefig(tmp_path / "tight.png", format="png", dpi=PNG_DPI, bbox_inches="tight")
    ours, tight = plt_image(png), plt_image(tmp_path / "tight.png")
    assert np.abs(np.subtract(ours.shape[:2], tight.shape[:2])).max() <= 1
    h, w = min(ours.shape[0], tight.shape[0]), min(ours.shape[1], tight.shape[1])
    assert np.mean(np.abs(ours[:h, :w] - tight[:h, :w]) > 0.05) < 0.05  # the same drawing


def plt_image(path: Path) -> np.ndarray:
    return plots.plt.imread(path)[..., :3]


def test_a_figure_path_that_is_not_png_is_refused_and_nothing_is_written(tmp_path):
    fig = plots.line_figure(np.arange(1, 4), {"a": np.ones(3)}, title="t", ylabel="y")
    with pytest.raises(ValidationError, match=r"must end in \.png"):
        save_figure_files(fig, tmp_path / "f.svg")
    assert list(tmp_path.iterdir()) == []


def _visible_ticks(ax) -> np.ndarray:
    lo, hi = ax.get_xlim()
    ticks = np.asarray(ax.get_xticks())
    return ticks[(ticks >= lo) & (ticks <= hi)]


@pytest.mark.parametrize("episodes", [[1, 2], [1, 2, 3], [3, 6]])
def test_episode_axes_have_integer_ticks(episodes):
    x = np.asarray(episodes)
    fig = plots.line_figure(x, {"a": np.ones(len(x))}, title="t", ylabel="y")
    ticks = _visible_ticks(fig.axes[0])
    assert len(ticks) >= 2 and np.array_equal(ticks, np.round(ticks)), ticks
    # Matplotlib's default would tick 1, 1.25, 1.5...: the integer locator is what fixes it.
    free = plots.line_figure(x, {"a": np.ones(len(x))}, title="t", ylabel="y", integer_x=False)
    assert not np.array_equal(_visible_ticks(free.axes[0]), np.round(_visible_ticks(free.axes[0])))


def _write_csv(path: Path, rows: list[dict[str, float]]) -> None:
    keys = list(rows[0])
    path.write_text(
        ",".join(keys) + "\n" + "".join(",".join(str(r[k]) for k in keys) + "\n" for r in rows)
    )


def test_the_reports_curves_are_written_in_both_formats(tmp_path):
    names = ("neuro", "plan", "prior", "explore", "shield")
    train = [
        {"episode": e, "return": 10.0 + e, "coverage": 0.1 * e, "violation_rate": 0.01,
         "kl": 1.0 / (e + 1), "spike_entropy": 2.5, **{f"decided_{n}": 0.2 for n in names}}
        for e in range(3)
    ]  # fmt: skip
    _write_csv(tmp_path / "metrics.csv", train)
    evals = [
        {"after_episode": a, "eval_episode": k, "coverage": 0.2 + 0.01 * k}
        for a in (2, 3)
        for k in range(2)
    ]
    _write_csv(tmp_path / "eval.csv", evals)
    figs = make_figures(tmp_path, load_config("demo"))
    drawn = sorted(name for name, _caption in figs)
    assert drawn == sorted(
        [
            "kl_divergence.png",
            "safety_violations.png",
            "spike_entropy.png",
            "who_decided.png",
            "training_curve.png",
            "coverage.png",
            "eval_coverage.png",
        ]
    )
    for name in drawn:
        assert_both_formats(tmp_path / "figures" / name)


def test_the_comparison_figure_of_a_committed_comparison_is_written_in_both_formats(tmp_path):
    result = json.loads((ROOT / "bench/results/paper-compare/compare.json").read_text())
    assert_both_formats(comparison_figure(result, tmp_path / "compare.png"))


@pytest.mark.parametrize(
    ("value", "text"),
    [
        (0.2, "0.2"),
        (50.0, "50"),
        (1e-7, "$10^{-7}$"),
        (2e-7, r"$2\times10^{-7}$"),
        (9.9996e-8, "$10^{-7}$"),
        (1000.0, "$10^{3}$"),
    ],
)
def test_log_axis_tick_labels_are_plain_or_mathtext(value, text):
    assert tick_label(value) == text


def test_the_trailing_mean_is_the_mean_of_the_last_window_finite_points():
    y = np.array([1.0, 2.0, np.nan, 4.0, 6.0])
    got = plots.trailing_mean(y, 2)
    np.testing.assert_allclose(got, [1.0, 1.5, 2.0, 4.0, 5.0])
    assert np.isnan(plots.trailing_mean(np.array([np.nan, np.nan]), 3)).all()
    assert plots.trailing_mean(np.array([]), 3).shape == (0,)


def _lines(fig):
    return {line.get_label(): line for line in fig.axes[0].get_lines()}


def test_a_long_series_is_drawn_faint_with_its_trailing_mean_bold_and_restarts_after_the_span():
    n = plots.SMOOTH_ABOVE + 40
    x = np.arange(1, n + 1)
    y = np.where(x <= 10, 100.0, 0.0) + x  # a jump where the demonstrations end
    fig = plots.line_figure(x, {"return": y}, title="t", ylabel="y", span=(1, 10, "demos"))
    bold = _lines(fig)["return"]
    assert bold.get_marker() in ("None", None, "")
    smoothed = bold.get_ydata()
    # The mean restarts after the span: episode 11's mean is its own value, not the demos'.
    assert smoothed[10] == y[10]
    assert smoothed[-1] == pytest.approx(y[-plots.SMOOTH_WINDOW :].mean())
    legend = fig.axes[0].get_legend()
    assert "mean of the last" in legend.get_title().get_text()
    assert "demos" in [t.get_text() for t in legend.get_texts()]
    short = plots.line_figure(x[:20], {"return": y[:20]}, title="t", ylabel="y")
    assert _lines(short)["return"].get_marker() == "o"  # a short series as given, with markers


def test_the_hybrids_demonstration_episodes_are_shaded_and_a_baselines_are_none():
    from qnm_hw.evaluation.report import _demonstrations

    hybrid = load_config("demo")
    assert hybrid.algo == "hybrid" and hybrid.neuro.demo_episodes > 0
    first, last, label = _demonstrations(hybrid)
    assert (first, last) == (1, hybrid.neuro.demo_episodes) and "demonstration" in label
    assert _demonstrations(hybrid.model_copy(update={"algo": "mappo"})) is None
