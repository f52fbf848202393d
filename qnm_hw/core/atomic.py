"""Files: atomic, verified writes and bounded reads of regular files.

Writes go to a temp file in the same folder, are fsynced, renamed into place, and the folder is
fsynced: a reader sees either the old file or the whole new one, never a half-written file,
even if the process is killed mid-write. The temp file is created by :func:`tempfile.mkstemp`
(mode 0600, so no other user can read a file being written) and given the mode the umask
allows (``0666 & ~umask``) before it is renamed, like any file ``open(..., "w")`` creates:
the user's umask decides who may read a run or a bundle, not this module.

A writer's I/O failure is raised as an :class:`OSError` naming the file it was writing (some
writers, e.g. safetensors, wrap ``ENOSPC`` in their own exception type), so the CLI can report
a full disk or a read-only file system as the user's environment, not as a bug.

Reads of every file the platform accepts from a user go through :func:`read_regular`: the path
must be a regular file (a FIFO would block forever, ``/dev/zero`` never ends, a directory or a
socket is not a file), it is opened without blocking, checked with ``fstat`` on the open
descriptor (not a path that could be swapped after the check), and read with the size bound
enforced while reading (a file that grows past its ``stat`` size is still cut off).
"""

from __future__ import annotations

import errno
import glob
import hashlib
import io
import json
import os
import re
import stat
import tempfile
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from qnm_hw.core.errors import FileFormatError, UserError

_CHUNK = 1 << 20


def _fsync_dir(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def current_umask() -> int:
    """The process umask, read without changing it where the OS allows (Linux /proc)."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)  # no /proc: the only portable way is to set it and put it back
    os.umask(mask)
    return mask


def file_mode() -> int:
    """Mode a new file gets under the current umask (``0666 & ~umask``)."""
    return 0o666 & ~current_umask()


def dir_mode() -> int:
    """Mode a new folder gets under the current umask (``0777 & ~umask``)."""
    return 0o777 & ~current_umask()


_OS_ERROR_IN_TEXT = re.compile(r"os error (\d+)|errno = (\d+)")


def _as_os_error(err: Exception, path: Path) -> OSError | None:
    """The OSError behind a writer's failure, naming ``path`` (None if it was not I/O)."""
    code = err.errno if isinstance(err, OSError) else None
    if code is None:
        found = _OS_ERROR_IN_TEXT.search(str(err))
        code = int(found.group(1) or found.group(2)) if found else None
    if code is None:
        return None
    return OSError(code, os.strerror(code), str(path))


def check_output_path(
    path: str | os.PathLike[str], *, folder: bool, what: str, example: str = "NAME.json"
) -> Path:
    """Refuse, before any work is done, an output path that cannot be written as asked.

    Checked up front so that a long job (a calibration, a training run) does not run for
    minutes and then fail on its last write: an existing path of the other kind (a folder
    where a file goes, a file where a folder goes), or an existing ancestor that is a file.

    Args:
        path: Where the output goes.
        folder: True if ``path`` is a folder to create or reuse, False if it is a file.
        what: What the path is for, as the message names it (e.g. "record file").
        example: A file name to suggest inside a folder given where a file goes.

    Raises:
        UserError: the path cannot be written; the message says which part is in the way.
    """
    p = Path(path)
    if folder and p.exists() and not p.is_dir():
        raise UserError(f"{what} {p} is a file, not a folder; choose a folder path for --out")
    if not folder and p.is_dir():
        raise UserError(f"{what} {p} is a folder; give the file to write, e.g. --out {p / example}")
    blocker = next((a for a in p.parents if a.exists()), None)
    if blocker is not None and not blocker.is_dir():
        raise UserError(
            f"{what} {p} cannot be written: {blocker} is a file, not a folder; choose another --out"
        )
    return p


#: A name that becomes one component of a path the platform writes: a profile, bundle or run
#: name. No separator, no control character, not starting with a dot (so never ``..`` and
#: never hidden), at most 128 characters.
_NAME = re.compile(r"[^./\\\x00-\x1f\x7f][^/\\\x00-\x1f\x7f]{0,127}")


def check_name(value: str, what: str, error: type[UserError] = UserError) -> str:
    """``value`` if it is safe as one path component (:data:`_NAME`), else ``error``.

    Every name that becomes part of a path goes through here, so a profile called
    ``../../../escaped-port`` is refused instead of writing outside the folder it names.
    """
    if not isinstance(value, str) or not _NAME.fullmatch(value):
        raise error(
            f"{what} {repr(value)[:80]} cannot name a file or folder: one name, no / or \\ "
            "or control characters, not starting with a dot, at most 128 characters"
        )
    return value


def refuse_special(path: Path, what: str = "file") -> None:
    """Refuse to write ``path`` if it exists and is not a regular file (``lstat``, not followed).

    A write replaces its target: a symbolic link, a FIFO, a device (``/dev/zero`` for a root
    user), a socket or a folder there is never replaced or written through.
    """
    try:
        mode = os.lstat(path).st_mode
    except FileNotFoundError:
        return
    except OSError:
        return  # unreadable: the write itself reports it, naming the file
    if not stat.S_ISREG(mode):
        kind = "symbolic link" if stat.S_ISLNK(mode) else _kind(mode) or "not a regular file"
        raise UserError(
            f"{what} {path} is a {kind}, not a regular file; refused (never replaced or written "
            "through): give the path of a regular file, or one that does not exist"
        )


#: The random part :mod:`tempfile` puts in a name (``mkstemp``/``mkdtemp``: 8 characters).
_TEMP_PART = r"[a-z0-9_]{8}"


def stale_temporaries(folder: Path, name: str, *, folders: bool = False) -> list[Path]:
    """The temporaries this module (or ``mkdtemp`` with the same pattern) left for ``name``.

    Only names of exactly the pattern written, ``.NAME.XXXXXXXX.tmp``, and only entries that
    ``lstat`` shows are regular files (``folders``: folders), never followed: a clean-up
    removes what a killed writer of ours left, nothing a user put there.
    """
    pattern = re.compile(rf"\.{re.escape(name)}\.{_TEMP_PART}\.tmp")
    want = stat.S_ISDIR if folders else stat.S_ISREG
    out = []
    for stale in folder.glob(f".{glob.escape(name)}.*.tmp"):
        try:
            mode = os.lstat(stale).st_mode
        except FileNotFoundError:
            continue
        if pattern.fullmatch(stale.name) and want(mode):
            out.append(stale)
    return out


def write_atomic(path: str | os.PathLike[str], writer: Callable[[Path], None]) -> Path:
    """Write a file atomically through ``writer(tmp_path)``, which must create ``tmp_path``.

    Use this for writers that want a path (h5py, safetensors, QPY, matplotlib).

    Raises:
        OSError: the write failed for a reason of the file system (full, read-only, no
            permission...), with ``filename`` the target ``path``.
    """
    path = Path(path)
    refuse_special(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # A writer killed mid-write leaves its temp file (never a partial ``path``): clear those.
    # Writers of one path are serialised by the caller (run directories hold a lock).
    for stale in stale_temporaries(path.parent, path.name):
        stale.unlink(missing_ok=True)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as err:  # name the file asked for, not the temp name (ENAMETOOLONG, ENOSPC)
        raise _as_os_error(err, path) from err
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        try:
            writer(tmp_path)
            with open(tmp_path, "rb+") as fh:
                os.fsync(fh.fileno())
            os.chmod(tmp_path, file_mode())
            os.replace(tmp_path, path)
            _fsync_dir(path.parent)
        except Exception as err:
            os_err = _as_os_error(err, path)
            if os_err is None:
                raise
            raise os_err from err
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise
    return path


def write_bytes_atomic(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically."""
    return write_atomic(path, lambda p: p.write_bytes(data))


def write_npz_atomic(
    path: str | os.PathLike[str], arrays: dict[str, np.ndarray], *, compressed: bool = False
) -> Path:
    """Write arrays as ``.npz`` atomically.

    The archive is built in memory first: numpy's zip writer does not close its archive when a
    write fails, and its finaliser then writes to a closed file and prints a traceback (seen
    on a full disk), so only complete bytes ever reach the file.
    """
    buf = io.BytesIO()
    save = np.savez_compressed if compressed else np.savez
    save(buf, **{k: np.ascontiguousarray(v) for k, v in arrays.items()})
    return write_bytes_atomic(path, buf.getvalue())


def dumps_json(obj: Any) -> str:
    """Deterministic, strict JSON (sorted keys, no NaN)."""
    return json.dumps(obj, indent=2, sort_keys=True, allow_nan=False) + "\n"


def write_json_atomic(path: str | os.PathLike[str], obj: Any) -> Path:
    """Write ``obj`` as strict JSON to ``path`` atomically."""
    return write_bytes_atomic(path, dumps_json(obj).encode("utf-8"))


def sha256_file(
    path: str | os.PathLike[str],
    limit: int = 1 << 40,
    what: str = "file",
    error: type[UserError] = FileFormatError,
) -> str:
    """Hex SHA-256 of a regular file's bytes, bounded: at most ``limit`` of them are hashed.

    Opened without following a symbolic link and without blocking (a FIFO), checked with
    ``fstat`` on the open descriptor, and refused *before* hashing when its size is over
    ``limit`` (a sparse 1 TiB file is never read), the bound also held while reading.

    Raises:
        FileFormatError: (or ``error``) a link, not a regular file, unreadable, or over
            ``limit``.
    """
    path = Path(path)
    flags = os.O_RDONLY | os.O_NONBLOCK | os.O_NOFOLLOW | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(path, flags)
    except OSError as err:
        if err.errno == errno.ELOOP:
            raise error(f"{what} {path} is a symbolic link; refused (never followed)") from None
        raise _read_error(path, what, err, error) from None
    st = os.fstat(fd)
    kind = _kind(st.st_mode)
    if kind is not None or st.st_size > limit:
        os.close(fd)
        if kind is not None:
            raise _not_regular(path, what, kind, error)
        raise error(f"{what} {path} is larger than the {_size_words(limit)} limit; not hashed")
    os.set_blocking(fd, True)
    with os.fdopen(fd, "rb") as fh:
        h, total = hashlib.sha256(), 0
        for chunk in iter(lambda: fh.read(_CHUNK), b""):
            total += len(chunk)
            if total > limit:
                raise error(f"{what} {path} grew past the {_size_words(limit)} limit while hashed")
            h.update(chunk)
    return h.hexdigest()


# ------------------------------------------------------------------------------------ reading
def _kind(mode: int) -> str | None:
    """What a non-regular file is, in words (None for a regular file)."""
    for test, name in (
        (stat.S_ISDIR, "folder"),
        (stat.S_ISFIFO, "FIFO (named pipe)"),
        (stat.S_ISCHR, "character device"),
        (stat.S_ISBLK, "block device"),
        (stat.S_ISSOCK, "socket"),
    ):
        if test(mode):
            return name
    return None if stat.S_ISREG(mode) else "special file"


def _size_words(n: int) -> str:
    for unit, scale in (("GiB", 1 << 30), ("MiB", 1 << 20), ("KiB", 1 << 10)):
        if n >= scale and n % scale == 0:
            return f"{n // scale} {unit}"
    return f"{n} bytes"


def _not_regular(path: Path, what: str, kind: str, error: type[UserError]) -> UserError:
    return error(f"{what} {path} is a {kind}, not a regular file; give the path of a regular file")


def _read_error(path: Path, what: str, err: OSError, error: type[UserError]) -> UserError:
    if isinstance(err, FileNotFoundError):
        return error(f"{what} {path} does not exist; check the path")
    if err.errno == errno.ENXIO:  # opening a socket
        return _not_regular(path, what, "socket", error)
    reason = os.strerror(err.errno) if err.errno else str(err)
    return error(f"cannot read {what} {path}: {reason}")


def read_regular(
    path: str | os.PathLike[str],
    limit: int,
    what: str = "file",
    error: type[UserError] = FileFormatError,
) -> bytes:
    """The bytes of the regular file ``path``, at most ``limit`` of them.

    The size bound holds while reading (``limit + 1`` bytes at most are ever read), so a file
    that lies about its size, grows, or never ends is refused without reading it whole.

    Args:
        path: The file.
        limit: Largest size accepted, in bytes.
        what: What the file is, for the message ("config file", "calibration record").
        error: The :class:`UserError` type raised (e.g. ``ConfigError`` for a config).

    Raises:
        FileFormatError: (or ``error``) missing, unreadable (permission denied...), not a
            regular file (folder, FIFO, device, socket), or over ``limit``.
    """
    path = Path(path)
    try:
        # O_NONBLOCK: opening a FIFO must not wait for a writer; fstat then refuses it.
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except OSError as err:
        if isinstance(err, IsADirectoryError):
            raise _not_regular(path, what, "folder", error) from None
        raise _read_error(path, what, err, error) from None
    try:
        st = os.fstat(fd)
        kind = _kind(st.st_mode)
        if kind is not None:
            raise _not_regular(path, what, kind, error)
        if st.st_size > limit:  # refused before reading (a sparse 1 TiB file costs nothing)
            raise error(
                f"{what} {path} is larger than the {_size_words(limit)} limit; "
                "is this the right file?"
            )
        os.set_blocking(fd, True)
        chunks, total = [], 0
        while True:
            chunk = os.read(fd, min(_CHUNK, limit + 1 - total))
            if not chunk:
                break
            chunks.append(chunk)
            total += len(chunk)
            if total > limit:
                raise error(
                    f"{what} {path} is larger than the {_size_words(limit)} limit; "
                    "is this the right file?"
                )
    except OSError as err:
        raise _read_error(path, what, err, error) from None
    finally:
        os.close(fd)
    return b"".join(chunks)


def read_text_regular(
    path: str | os.PathLike[str],
    limit: int,
    what: str = "file",
    error: type[UserError] = FileFormatError,
) -> str:
    """:func:`read_regular`, decoded as UTF-8 (a clean error if it is not)."""
    data = read_regular(path, limit, what, error)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        raise error(f"{what} {path} is not UTF-8 text; is this the right file?") from None


def load_npz_bytes(data: bytes, limit: int, where: str) -> dict[str, np.ndarray]:
    """Arrays of an ``.npz`` held in memory, without pickle, decompressed size bounded first.

    An npz is a zip: every member's size is declared in the zip directory and ``zipfile``
    never inflates a member past it, so the sum of the declared sizes bounds what loading
    allocates (a compressed member cannot expand into a bomb).

    Raises:
        FileFormatError: not a valid npz, or its arrays hold more than ``limit`` bytes.
    """
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as zf:
            members = zf.infolist()
        total = sum(m.file_size for m in members)
        if total > limit or len(members) > 100_000:
            raise FileFormatError(
                f"{where}: arrays hold {total} bytes in {len(members)} members, over the "
                f"{_size_words(limit)} limit"
            )
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            return {k: npz[k] for k in npz.files}
    except FileFormatError:
        raise
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as err:
        raise FileFormatError(f"{where}: not a valid npz ({type(err).__name__})") from None
