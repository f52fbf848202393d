"""Optional TensorBoard scalars beside ``metrics.csv`` (``--tensorboard``, extra ``tensorboard``).

``metrics.csv`` and ``eval.csv`` stay the record of a run; this writes the same numbers as
TensorBoard event files in ``RUN/tensorboard/`` so a user can watch a run live with
``tensorboard --logdir runs``: every numeric column of a training episode as ``train/KEY`` at
step = episodes done, and the mean over each evaluation's episodes as ``eval/KEY`` at the same
step. The writer is PyTorch's own (``torch.utils.tensorboard.SummaryWriter``), which needs the
``tensorboard`` package; without it a run asking for scalars is refused before it starts.
"""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path
from typing import Any

import numpy as np

from qnm_hw.core.errors import UserError

FOLDER = "tensorboard"


def check_available() -> None:
    """Raise :class:`UserError` unless the ``tensorboard`` package is installed."""
    if importlib.util.find_spec("tensorboard") is None:
        raise UserError(
            "--tensorboard (train.tensorboard = true) needs the tensorboard package: "
            "pip install 'qnm-hw[tensorboard]', or run without it (metrics.csv has every number)"
        )


class ScalarLog:
    """TensorBoard event files in ``run_dir/tensorboard``; use as a context manager."""

    def __init__(self, run_dir: str | Path) -> None:
        check_available()
        # Imported here: tensorboard is an optional extra, and importing it costs ~1 s.
        from torch.utils.tensorboard import SummaryWriter

        self._writer = SummaryWriter(log_dir=str(Path(run_dir) / FOLDER))

    def episode(self, step: int, metrics: dict[str, Any]) -> None:
        """One training episode's metrics as ``train/KEY`` at ``step``."""
        self._scalars("train", step, metrics)

    def evaluation(self, step: int, rows: list[dict[str, Any]]) -> None:
        """The mean of one evaluation's episodes as ``eval/KEY`` at ``step``."""
        if not rows:
            return
        keys = [k for k in rows[0] if k not in ("after_episode", "eval_episode")]
        means = {}
        for k in keys:
            vals = [r[k] for r in rows if isinstance(r.get(k), int | float)]
            if vals:
                means[k] = float(np.mean(vals))
        self._scalars("eval", step, means)

    def _scalars(self, prefix: str, step: int, metrics: dict[str, Any]) -> None:
        for key, value in metrics.items():
            if key == "episode" or isinstance(value, bool) or not isinstance(value, int | float):
                continue
            if math.isfinite(value):
                self._writer.add_scalar(f"{prefix}/{key}", float(value), global_step=step)
        self._writer.flush()  # a live `tensorboard --logdir` sees each episode as it ends

    def close(self) -> None:
        """Flush and close the event file."""
        self._writer.close()

    def __enter__(self) -> ScalarLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
