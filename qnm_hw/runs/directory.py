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
import errno
import fcntl
import hashlib
import io
import os
import re
import shutil
import stat
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
from safetensors.torch import load as load_tensors
from safetensors.torch import save_file

from qnm_hw.core.atomic import (
    _fsync_dir,
    dumps_json,
    load_npz_bytes,
    read_regular,
    read_text_regular,
    sha256_file,
    write_atomic,
    write_bytes_atomic,
    write_npz_atomic,
)
from qnm_hw.core.checkpoint import Checkpoint
from qnm_hw.core.errors import FileFormatError, UserError
from qnm_hw.core.parsing import loads_json

CHECKPOINT_FORMAT = 1
_FILES = ("tensors.safetensors", "arrays.npz", "state.json")
#: Largest checkpoint file read (replay buffers of the paper preset are well under it).
MAX_CHECKPOINT_FILE_BYTES = 4 << 30
MAX_STATE_BYTES = 256 << 20
MAX_MANIFEST_BYTES = 1 << 20


#: A checkpoint's name, exactly (``ep-000012``); and the temporary folder it is written in.
CHECKPOINT_TAG = re.compile(r"ep-[0-9]{6,}")
_CHECKPOINT_TMP = re.compile(r"ep-[0-9]{6,}\.tmp-[0-9]+")


def _is_folder(path: Path) -> bool:
    """``path`` is a real folder (``lstat``: a symbolic link to one is not)."""
    try:
        return stat.S_ISDIR(os.lstat(path).st_mode)
    except OSError:
        return False


class RunLocked(UserError):
    """Another process is writing this run directory."""


def _open_lock(path: Path, write: bool = True) -> io.TextIOWrapper:
    """Open (or create) the lock file, never through a symlink and only if it is a file.

    ``O_NOFOLLOW``: a ``.lock`` that is a symlink would otherwise have its target truncated
    and overwritten with a process id. ``O_NONBLOCK``: a FIFO planted there must not hang.
    ``write=False``: open an existing lock read-only (a shared lock of a reader).
    """
    flags = os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC
    flags |= os.O_RDWR | os.O_CREAT if write else os.O_RDONLY
    try:
        fd = os.open(path, flags, 0o666)
    except OSError as err:
        if err.errno == errno.ELOOP:
            raise UserError(
                f"{path} is a symbolic link; a run's lock must be a plain file (never followed): "
                "remove it and run again"
            ) from None
        raise
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        raise UserError(f"{path} is not a plain file; remove it and run again")
    os.set_blocking(fd, True)
    return open(fd, "a+" if write else "r", encoding="utf-8")  # noqa: SIM115 - held while locked


def _locked_error(path: Path, what: str, fh: io.TextIOWrapper) -> RunLocked:
    fh.seek(0)
    owner = fh.read(32).strip() or "unknown"
    return RunLocked(
        f"{what} {path} is in use by another qnm-hw process (pid {owner}); wait for it to "
        "finish or choose another --out"
    )


@contextmanager
def folder_lock(folder: Path, what: str) -> Iterator[io.TextIOWrapper]:
    """Hold ``folder/.lock`` exclusively (``flock``): the one lock of every writer of a folder.

    A run directory (:meth:`RunDirectory.locked`), a comparison folder, a report: a second
    writer is refused with one line naming the holder's pid, never interleaved.
    """
    folder.mkdir(parents=True, exist_ok=True)
    fh = _open_lock(folder / ".lock")
    try:
        fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        err = _locked_error(folder, what, fh)
        fh.close()
        raise err from None
    fh.seek(0)
    fh.truncate()
    fh.write(str(os.getpid()))
    fh.flush()
    try:
        yield fh
    finally:
        fcntl.flock(fh.fileno(), fcntl.LOCK_UN)
        fh.close()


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
        with folder_lock(self.path, "run directory") as fh:
            self._lock_fh = fh
            try:
                self._remove_partial()
                yield self
            finally:
                self._lock_fh = None

    @contextmanager
    def reading(self) -> Iterator[RunDirectory]:
        """Read the run while no writer holds its lock (a shared lock; nothing is written).

        For readers that must not see a run mid-write (``export`` reading a checkpoint while
        a resumed run prunes it). A run that was never locked has no ``.lock``: nothing to
        wait for. A read-only run folder can be read.
        """
        lock = self.path / ".lock"
        if not os.path.lexists(lock):
            yield self
            return
        fh = _open_lock(lock, write=False)
        try:
            try:
                fcntl.flock(fh.fileno(), fcntl.LOCK_SH | fcntl.LOCK_NB)
            except BlockingIOError:
                raise _locked_error(self.path, "run directory", fh) from None
            yield self
        finally:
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
        "provenance.json",
    )
    RUN_FOLDERS = ("checkpoints", "figures", "tensorboard")

    def clear_run(self) -> None:
        """Remove the run's own files (call under :meth:`locked`); leave everything else.

        ``evaluations/`` and any file a user put in the folder (or in ``checkpoints/``) stay,
        so replacing a run (``make demo``) never deletes what the run did not write.
        """
        for name in self.RUN_FILES:
            (self.path / name).unlink(missing_ok=True)
        self.discard_checkpoints()
        if self._checkpoint_folder() and not any(self.ckpt_dir.iterdir()):
            self.ckpt_dir.rmdir()
        for name in self.RUN_FOLDERS[1:]:
            if _is_folder(self.path / name):  # never through a symbolic link
                shutil.rmtree(self.path / name, ignore_errors=True)

    def discard_checkpoints(self) -> None:
        """Remove every checkpoint (``resume --restart``: the run trains again from 0).

        Only the checkpoints and ``LATEST``: anything else a user put in ``checkpoints/`` stays.
        """
        for tag in self.checkpoint_tags():
            shutil.rmtree(self.ckpt_dir / tag, ignore_errors=True)
        if self._checkpoint_folder():
            (self.ckpt_dir / "LATEST").unlink(missing_ok=True)

    def _checkpoint_folder(self) -> bool:
        """Whether ``checkpoints/`` exists; a symbolic link (or a file) there is refused.

        Never followed: checkpoints written through it would land, and be pruned, in a folder
        this run did not make.
        """
        if not os.path.lexists(self.ckpt_dir):
            return False
        if not _is_folder(self.ckpt_dir):
            kind = "a symbolic link" if self.ckpt_dir.is_symlink() else "not a folder"
            raise UserError(
                f"{self.ckpt_dir} is {kind}; a run's checkpoints are a plain folder it made "
                "(never followed): move it away and run again"
            )
        return True

    def _remove_partial(self) -> None:
        # A kill during a checkpoint leaves its temporary folder, never renamed: discard it
        # (exactly that name, a real folder: nothing else).
        if self._checkpoint_folder():
            for stray in self.ckpt_dir.iterdir():
                if _CHECKPOINT_TMP.fullmatch(stray.name) and _is_folder(stray):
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
        """Write a complete, verified checkpoint and point ``LATEST`` at it.

        A write that fails (disk full, interrupted) removes its temporary folder again; the
        previous checkpoints and ``LATEST`` are untouched until the new one is complete.
        """
        if not CHECKPOINT_TAG.fullmatch(tag):
            raise ValueError(f"not a checkpoint tag: {tag!r}")
        if not self._checkpoint_folder():
            self.ckpt_dir.mkdir(parents=True)
        final = self.ckpt_dir / tag
        tmp = self.ckpt_dir / f"{tag}.tmp-{os.getpid()}"
        if _is_folder(tmp):
            shutil.rmtree(tmp)
        tmp.mkdir()
        try:
            self._write_checkpoint_files(tmp, tag, ckpt)
            if _is_folder(final):
                shutil.rmtree(final)
            os.replace(tmp, final)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        _fsync_dir(self.ckpt_dir)
        write_bytes_atomic(self.ckpt_dir / "LATEST", tag.encode("utf-8"))
        for old in self.checkpoint_tags()[:-keep]:
            shutil.rmtree(self.ckpt_dir / old, ignore_errors=True)
        return final

    @staticmethod
    def _write_checkpoint_files(tmp: Path, tag: str, ckpt: Checkpoint) -> None:
        tensors = {k: v.detach().cpu().contiguous() for k, v in ckpt.tensors.items()}
        write_atomic(tmp / "tensors.safetensors", lambda p: save_file(tensors, str(p)))
        write_npz_atomic(tmp / "arrays.npz", ckpt.arrays)
        write_bytes_atomic(tmp / "state.json", dumps_json(ckpt.state).encode("utf-8"))
        manifest = {
            "format": CHECKPOINT_FORMAT,
            "tag": tag,
            "sha256": {name: sha256_file(tmp / name) for name in _FILES},
            "bytes": {name: os.lstat(tmp / name).st_size for name in _FILES},
        }
        write_bytes_atomic(tmp / "MANIFEST.json", dumps_json(manifest).encode("utf-8"))

    def checkpoint_tags(self) -> list[str]:
        """Names of complete-looking checkpoints, oldest first.

        Exactly the tags a run writes (``ep-NNNNNN``), and only real folders (``lstat``): a
        user's folder, a symbolic link or a file in ``checkpoints/`` is never a checkpoint, so
        pruning, rewinding and ``--restart`` never remove it.
        """
        if not self._checkpoint_folder():
            return []
        tags = [p.name for p in self.ckpt_dir.iterdir() if CHECKPOINT_TAG.fullmatch(p.name)]
        return sorted(t for t in tags if _is_folder(self.ckpt_dir / t))

    @staticmethod
    def _limits(manifest: dict[str, Any]) -> dict[str, int]:
        """The most bytes each checkpoint file may have.

        Its manifest size (checkpoints since issue 39 record them), never more than the bound.
        """
        sizes = manifest.get("bytes")
        sizes = sizes if isinstance(sizes, dict) else {}
        out = {}
        for name in _FILES:
            bound = MAX_STATE_BYTES if name == "state.json" else MAX_CHECKPOINT_FILE_BYTES
            size = sizes.get(name)
            ok = isinstance(size, int) and not isinstance(size, bool) and 0 <= size <= bound
            out[name] = size if ok else bound
        return out

    def _manifest_hashes(self, tag: str) -> tuple[dict[str, str], dict[str, int]]:
        """Each file's hash and size bound, from the checkpoint's manifest."""
        folder = self.ckpt_dir / tag
        try:
            raw = read_regular(folder / "MANIFEST.json", MAX_MANIFEST_BYTES, "checkpoint manifest")
            manifest = loads_json(raw, "MANIFEST.json")
        except UserError as err:
            raise FileFormatError(f"checkpoint {folder}: unreadable manifest ({err})") from None
        if not isinstance(manifest, dict) or manifest.get("format") != CHECKPOINT_FORMAT:
            raise FileFormatError(f"checkpoint {folder}: unknown checkpoint format")
        hashes = manifest.get("sha256")
        if not isinstance(hashes, dict) or set(hashes) != set(_FILES):
            raise FileFormatError(f"checkpoint {folder}: manifest does not list its files")
        return hashes, self._limits(manifest)

    def verify_checkpoint(self, tag: str) -> None:
        """Raise :class:`FileFormatError` unless every file matches the manifest.

        Bounded: each file's size is compared with its manifest size (or the file bound)
        before a byte of it is hashed, so a sparse 1 TiB file costs one ``fstat``.
        """
        folder = self.ckpt_dir / tag
        hashes, sizes = self._manifest_hashes(tag)
        for name, digest in hashes.items():
            try:
                actual = sha256_file(folder / name, sizes[name], "checkpoint file")
            except UserError as err:
                raise FileFormatError(f"checkpoint {folder}: {err}") from None
            if actual != digest:
                raise FileFormatError(f"checkpoint {folder}: {name} does not match its hash")

    def _verified_bytes(self, tag: str) -> dict[str, bytes]:
        """Each checkpoint file read once (bounded) and checked against the manifest."""
        folder = self.ckpt_dir / tag
        data = {}
        hashes, sizes = self._manifest_hashes(tag)
        for name, digest in hashes.items():
            limit = sizes[name]
            path = folder / name
            if path.is_symlink():
                raise FileFormatError(f"checkpoint {folder}: {name} is a symbolic link")
            try:
                raw = read_regular(path, limit, "checkpoint file")
            except UserError as err:
                raise FileFormatError(f"checkpoint {folder}: {err}") from None
            if hashlib.sha256(raw).hexdigest() != digest:
                raise FileFormatError(f"checkpoint {folder}: {name} does not match its hash")
            data[name] = raw
        return data

    def load_checkpoint(self, tag: str) -> Checkpoint:
        """Load one checkpoint: each file read once, hash-checked, then parsed from memory."""
        folder = self.ckpt_dir / tag
        raw = self._verified_bytes(tag)
        where = f"checkpoint {folder}"
        try:
            tensors = load_tensors(raw["tensors.safetensors"])
            state = loads_json(raw["state.json"], "state.json")
        except Exception as err:  # safetensors raises its own error type on damaged headers
            raise FileFormatError(f"{where}: {err.__class__.__name__}: {err}") from None
        arrays = load_npz_bytes(raw["arrays.npz"], MAX_CHECKPOINT_FILE_BYTES, where)
        if not isinstance(state, dict):
            raise FileFormatError(f"{where}: state.json is not a table")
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

    def unverifiable(self) -> str | None:
        """Why the run cannot resume when it has checkpoints and none verifies (else None)."""
        tags = self.checkpoint_tags()
        first_reason = None
        for tag in reversed(tags):
            try:
                self.verify_checkpoint(tag)
                return None
            except FileFormatError as err:
                first_reason = first_reason or str(err)
        if first_reason is None:
            return None
        return f"none of its {len(tags)} checkpoints verifies (newest: {first_reason})"

    def load_latest(self) -> tuple[str, Checkpoint] | None:
        """The newest checkpoint that verifies (LATEST first, then older ones), or None."""
        tags = self.checkpoint_tags()
        latest = self.ckpt_dir / "LATEST"
        if latest.is_file() and not latest.is_symlink():
            try:
                name = read_text_regular(latest, 256, "checkpoint pointer").strip()
            except UserError:
                name = ""  # a damaged pointer: the newest checkpoint that verifies wins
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
