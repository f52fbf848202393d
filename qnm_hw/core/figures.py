"""Figure files as a paper takes them: a vector PDF beside a 300-dpi PNG, each written atomically.

Every figure the project draws (run reports, the comparison, the environment's maps, the
benchmarks' figures) is saved through :func:`save_figure_files`, so each ``NAME.png`` (what the
markdown reports show) has a ``NAME.pdf`` beside it (what LaTeX includes; text stays text).
It takes a matplotlib figure but imports nothing of matplotlib: the caller's figure saves itself.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from qnm_hw.core.atomic import write_atomic
from qnm_hw.core.errors import ValidationError

#: Resolution of the PNG (a journal's minimum for line art is 300 dpi).
PNG_DPI = 300
#: The vector format written beside each PNG.
VECTOR_SUFFIX = ".pdf"
#: White space kept around what is drawn (matplotlib's ``savefig.pad_inches`` default).
PAD_INCHES = 0.1


def vector_path(png: str | os.PathLike[str]) -> Path:
    """The vector file written beside the PNG ``png``: same name, :data:`VECTOR_SUFFIX`."""
    return Path(png).with_suffix(VECTOR_SUFFIX)


def save_figure_files(fig: Any, path: str | os.PathLike[str]) -> Path:
    """Write ``fig`` as the PNG ``path`` (300 dpi) and as PDF beside it; returns the PNG's path.

    Both are cropped to what is drawn, padded by :data:`PAD_INCHES` (the crop of
    ``bbox_inches="tight"``), and laid out once for both (:func:`laid_out`); the PDF carries
    no creation date, so redrawing the same data writes the same bytes. The PDF is written
    first: a PNG that exists always has its vector twin.

    Raises:
        ValidationError: ``path`` does not end in ``.png``.
    """
    png = Path(path)
    if png.suffix != ".png":
        raise ValidationError(f"figure path {png} must end in .png (the PDF is written beside it)")
    with laid_out(fig) as box:
        write_atomic(
            vector_path(png),
            lambda p: fig.savefig(
                p, format="pdf", bbox_inches=box, metadata={"CreationDate": None}
            ),
        )
        return write_atomic(
            png, lambda p: fig.savefig(p, format="png", dpi=PNG_DPI, bbox_inches=box)
        )


@contextmanager
def laid_out(fig: Any) -> Iterator[Any]:
    """``fig`` laid out once, its layout held still inside; yields the box of what it draws.

    What ``savefig(bbox_inches="tight")`` does before each file, done once: the figure's
    layout engine (constrained layout) places the axes, a pass that draws nothing, and the box
    of everything drawn is measured, padded by :data:`PAD_INCHES`. Inside, the figure has no
    layout engine (each save would lay it out and crop it again: a quarter of a figure's save
    time, 2.6 s to 1.9 s of CPU for a 12-panel comparison figure); on leaving, its engine is
    back. A canvas without a
    renderer of its own (not Agg) yields ``"tight"``: savefig then finds the box per file.
    """
    renderer = getattr(fig.canvas, "get_renderer", None)
    if renderer is None:  # a canvas that cannot measure without saving: savefig's own way
        yield "tight"
        return
    fig.draw_without_rendering()
    engine = fig.get_layout_engine()
    box = fig.get_tightbbox(renderer()).padded(PAD_INCHES)
    fig.set_layout_engine(None)  # no engine: savefig then skips its own layout pass
    try:
        yield box
    finally:
        fig.set_layout_engine(engine)
