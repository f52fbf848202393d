"""Figure files as a paper takes them: a vector PDF beside a 300-dpi PNG, each written atomically.

Every figure the project draws (run reports, the comparison, the environment's maps, the
benchmarks' figures) is saved through :func:`save_figure_files`, so each ``NAME.png`` (what the
markdown reports show) has a ``NAME.pdf`` beside it (what LaTeX includes; text stays text).
It takes a matplotlib figure but imports nothing of matplotlib: the caller's figure saves itself.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from qnm_hw.core.atomic import write_atomic
from qnm_hw.core.errors import ValidationError

#: Resolution of the PNG (a journal's minimum for line art is 300 dpi).
PNG_DPI = 300
#: The vector format written beside each PNG.
VECTOR_SUFFIX = ".pdf"


def vector_path(png: str | os.PathLike[str]) -> Path:
    """The vector file written beside the PNG ``png``: same name, :data:`VECTOR_SUFFIX`."""
    return Path(png).with_suffix(VECTOR_SUFFIX)


def save_figure_files(fig: Any, path: str | os.PathLike[str]) -> Path:
    """Write ``fig`` as the PNG ``path`` (300 dpi) and as PDF beside it; returns the PNG's path.

    Both are cropped to what is drawn (``bbox_inches="tight"``); the PDF carries no creation
    date, so redrawing the same data writes the same bytes. The PDF is written first: a PNG
    that exists always has its vector twin.

    Raises:
        ValidationError: ``path`` does not end in ``.png``.
    """
    png = Path(path)
    if png.suffix != ".png":
        raise ValidationError(f"figure path {png} must end in .png (the PDF is written beside it)")
    write_atomic(
        vector_path(png),
        lambda p: fig.savefig(
            p, format="pdf", bbox_inches="tight", metadata={"CreationDate": None}
        ),
    )
    return write_atomic(
        png, lambda p: fig.savefig(p, format="png", dpi=PNG_DPI, bbox_inches="tight")
    )
