"""The run directory: a lock, the resolved config, metrics, and verified atomic checkpoints.

Layout::

    RUN/
      .lock                  held (flock) by the one process writing this run
      config.toml            the resolved run config
      metrics.csv            one row per episode (rewritten atomically)
      checkpoints/
        LATEST               name of the newest complete checkpoint
        ep-000012/           tensors.safetensors, arrays.npz, state.json, MANIFEST.json

A checkpoint is written into a temporary folder, every file fsynced, a manifest of SHA-256
hashes written last, then the folder is renamed into place and ``LATEST`` replaced
atomically. Loading verifies every hash; a checkpoint that fails is skipped for the previous
one. Nothing here unpickles: tensors are safetensors, arrays npz with ``allow_pickle=False``,
the rest JSON.
"""

from __future__ import annotations

import csv
import fcntl
import io
import json
import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
from safetensors.torch import load_file, save_file

from qnm_hw.core.atomic import _fsync_dir, dumps_json, sha256_file, write_atomic, write_bytes_atomic
from qnm_hw.core.checkpoint import Checkpoint
from qnm_hw.core.errors import FileFormatError, UserError

CHECKPOINT_FORMAT = 1
_FILES = ("tensors.safetensors", "arrays.npz", "state.json")


class RunLocked(UserError):
    """Another process is writing this run directory."""


def _write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    with open(path, "wb") as fh:
        np.savez(fh, **{k: np.ascontiguousarray(v) for k, v in arrays.items()})


def _read_npz(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


class RunDirectory:
    """A run's folder on disk. Use :meth:`locked` around anything that writes it."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self.ckpt_dir = self.path / "checkpoints"
        self._lock_fh: io.TextIOWrapper | None = None

    # -- locking ---------------------------------------------------------------------------
    @contextmanager
    def locked(self) -> Iterator[RunDirectory]:
        """Hold the run's lock; a second writer is refused instead of interleaving."""
        self.path.mkdir(parents=True, exist_ok=True)
        fh = open(self.path / ".lock", "a+")  # noqa: SIM115 - held for the context's duration
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            fh.seek(0)
            owner = fh.read().strip() or "unknown"
            fh.close()
            raise RunLocked(
                f"run directory {self.path} is in use by another qnm-hw process (pid {owner}); "
                "wait for it to finish or choose another --out"
            ) from None
        fh.seek(0)
        fh.truncate()
        fh.write(str(os.getpid()))
        fh.flush()
        self._lock_fh = fh
        try:
            self._remove_partial()
            yield self
        finally:
            self._lock_fh = None
            fcntl.flock(fh.fileno(), fcntl.LOCK_UN)
            fh.close()

    def discard_unstarted(self, *, remove_folder: bool) -> None:
        """Remove the config and lock of a run whose set-up failed before its first episode.

        Args:
            remove_folder: Also remove the run folder itself if it is then empty (it was made
                by this run).
        """
        for name in ("config.toml", ".lock"):
            (self.path / name).unlink(missing_ok=True)
        if remove_folder and self.path.is_dir() and not any(self.path.iterdir()):
            self.path.rmdir()

    # What a run writes into its folder; :meth:`clear_run` removes exactly these.
    RUN_FILES = (
        "config.toml",
        "metrics.csv",
        "eval.csv",
        "trace.npz",
        "causal_graph.json",
        "report.md",
    )
    RUN_FOLDERS = ("checkpoints", "figures", "tensorboard")

    def clear_run(self) -> None:
        """Remove the run's own files (call under :meth:`locked`); leave everything else.

        ``evaluations/`` and any file a user put in the folder stay, so replacing a run (``make
        demo``) never deletes what the run did not write.
        """
        for name in self.RUN_FILES:
            (self.path / name).unlink(missing_ok=True)
        for name in self.RUN_FOLDERS:
            shutil.rmtree(self.path / name, ignore_errors=True)

    def _remove_partial(self) -> None:
        # A kill during a checkpoint leaves a .tmp folder that was never renamed: discard it.
        if self.ckpt_dir.is_dir():
            for stray in self.ckpt_dir.glob("*.tmp*"):
                shutil.rmtree(stray, ignore_errors=True)

    # -- files -----------------------------------------------------------------------------
    def write_text(self, name: str, text: str) -> Path:
        """Write a file in the run directory atomically."""
        return write_bytes_atomic(self.path / name, text.encode("utf-8"))

    def write_metrics(self, rows: list[dict[str, Any]], name: str = "metrics.csv") -> Path:
        """Rewrite a metrics CSV atomically; columns are the union of the rows' keys, in order."""
        columns: list[str] = []
        for row in rows:
            columns.extend(k for k in row if k not in columns)
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=columns, lineterminator="\n")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: _csv_value(row.get(k)) for k in columns})
        return write_bytes_atomic(self.path / name, buf.getvalue().encode("utf-8"))

    # -- checkpoints -----------------------------------------------------------------------
    def save_checkpoint(self, tag: str, ckpt: Checkpoint, keep: int = 2) -> Path:
        """Write a complete, verified checkpoint and point ``LATEST`` at it."""
        self.ckpt_dir.mkdir(parents=True, exist_ok=True)
        final = self.ckpt_dir / tag
        tmp = self.ckpt_dir / f"{tag}.tmp-{os.getpid()}"
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir()
        tensors = {k: v.detach().cpu().contiguous() for k, v in ckpt.tensors.items()}
        write_atomic(tmp / "tensors.safetensors", lambda p: save_file(tensors, str(p)))
        write_atomic(tmp / "arrays.npz", lambda p: _write_npz(p, ckpt.arrays))
        write_bytes_atomic(tmp / "state.json", dumps_json(ckpt.state).encode("utf-8"))
        manifest = {
            "format": CHECKPOINT_FORMAT,
            "tag": tag,
            "sha256": {name: sha256_file(tmp / name) for name in _FILES},
        }
        write_bytes_atomic(tmp / "MANIFEST.json", dumps_json(manifest).encode("utf-8"))
        if final.exists():
            shutil.rmtree(final)
        os.replace(tmp, final)
        _fsync_dir(self.ckpt_dir)
        write_bytes_atomic(self.ckpt_dir / "LATEST", tag.encode("utf-8"))
        for old in self.checkpoint_tags()[:-keep]:
            shutil.rmtree(self.ckpt_dir / old, ignore_errors=True)
        return final

    def checkpoint_tags(self) -> list[str]:
        """Names of complete-looking checkpoints, oldest first."""
        if not self.ckpt_dir.is_dir():
            return []
        return sorted(
            p.name for p in self.ckpt_dir.iterdir() if p.is_dir() and ".tmp" not in p.name
        )

    def verify_checkpoint(self, tag: str) -> None:
        """Raise :class:`FileFormatError` unless every file matches the manifest."""
        folder = self.ckpt_dir / tag
        try:
            manifest = json.loads((folder / "MANIFEST.json").read_text(encoding="utf-8"))
        except (OSError, ValueError) as err:
            raise FileFormatError(f"checkpoint {folder}: unreadable manifest ({err})") from None
        if not isinstance(manifest, dict) or manifest.get("format") != CHECKPOINT_FORMAT:
            raise FileFormatError(f"checkpoint {folder}: unknown checkpoint format")
        hashes = manifest.get("sha256")
        if not isinstance(hashes, dict) or set(hashes) != set(_FILES):
            raise FileFormatError(f"checkpoint {folder}: manifest does not list its files")
        for name, digest in hashes.items():
            path = folder / name
            if not path.is_file() or sha256_file(path) != digest:
                raise FileFormatError(f"checkpoint {folder}: {name} does not match its hash")

    def load_checkpoint(self, tag: str) -> Checkpoint:
        """Load one checkpoint after verifying it."""
        self.verify_checkpoint(tag)
        folder = self.ckpt_dir / tag
        try:
            tensors = load_file(str(folder / "tensors.safetensors"))
            arrays = _read_npz(folder / "arrays.npz")
            state = json.loads((folder / "state.json").read_text(encoding="utf-8"))
        except (OSError, ValueError) as err:
            raise FileFormatError(f"checkpoint {folder}: {err.__class__.__name__}: {err}") from None
        return Checkpoint(tensors=tensors, arrays=arrays, state=state)

    def check_tag(self, tag: str) -> list[str]:
        """The checkpoint tags, oldest first, if ``tag`` is one of them; else UserError."""
        tags = self.checkpoint_tags()
        if tag not in tags:
            have = ", ".join(tags) or "none"
            raise UserError(f"{self.path} has no checkpoint {tag!r}; it has: {have}")
        return tags

    def rewind_to(self, tag: str) -> tuple[str, Checkpoint]:
        """Load checkpoint ``tag`` and remove the newer ones (call under :meth:`locked`).

        Raises:
            UserError: no such checkpoint (the message lists the ones there are).
        """
        tags = self.check_tag(tag)
        ckpt = self.load_checkpoint(tag)
        for newer in tags[tags.index(tag) + 1 :]:
            shutil.rmtree(self.ckpt_dir / newer, ignore_errors=True)
        write_bytes_atomic(self.ckpt_dir / "LATEST", tag.encode("utf-8"))
        return tag, ckpt

    def load_latest(self) -> tuple[str, Checkpoint] | None:
        """The newest checkpoint that verifies (LATEST first, then older ones), or None."""
        tags = self.checkpoint_tags()
        latest = self.ckpt_dir / "LATEST"
        if latest.is_file():
            name = latest.read_text(encoding="utf-8").strip()
            if name in tags:
                tags.remove(name)
                tags.append(name)
        for tag in reversed(tags):
            try:
                return tag, self.load_checkpoint(tag)
            except FileFormatError:
                continue
        return None


def _csv_value(value: Any) -> Any:
    if isinstance(value, float):
        return repr(value)  # round-trips exactly, so resumed runs compare byte for byte
    if isinstance(value, np.floating):
        return repr(float(value))
    if isinstance(value, np.integer):
        return int(value)
    return "" if value is None else value
