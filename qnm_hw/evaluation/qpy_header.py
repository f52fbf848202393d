"""The header of a QPY file, read by us (per the QPY format specification) before qiskit is.

qiskit's QPY reader allocates what the header declares: a circuit header whose ``num_qubits``
is 2^32-1 makes it ask for 64 GiB and abort the whole process (SIGABRT, not an exception).
So a bundle's ``planner.qpy`` is read here first, field by field, with :mod:`struct`: the
file header, the program table, the circuit header and the register table, and every count
in them is compared with what the bundle's manifest and planner settings say the circuit is
(and with the file's own length) before :func:`qiskit.qpy.load` sees a byte.

Layout (QPY versions 12 and later; all integers big-endian)::

    FILE_HEADER   "QISKIT", u8 qpy_version, u8 major, u8 minor, u8 patch, u64 num_programs,
                  char symbolic_encoding
    TYPE_KEY      char ('q': a circuit)
    TABLE         u64 offset per program (version 16 and later)
    HEADER        u16 name_size, char global_phase_type, u16 global_phase_size, u32 num_qubits,
                  u32 num_clbits, u64 metadata_size, u32 num_registers, u64 num_instructions,
                  u32 num_vars
    name, global phase, metadata (JSON), then num_registers times:
    REGISTER      char type, bool standalone, u32 size, u16 name_size, bool in_circuit;
                  name; size x i64 indices
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from qnm_hw.core.errors import FileFormatError
from qnm_hw.core.parsing import loads_json

#: QPY versions whose layout is the one above (12: num_vars; 16: the program table).
MIN_VERSION, MAX_VERSION = 12, 17
_FILE = struct.Struct("!6sBBBBQc")
_TABLE = struct.Struct("!Q")
_HEADER = struct.Struct("!H1cHIIQIQI")
_REGISTER = struct.Struct("!1c?IH?")


class QpyHeaderError(FileFormatError):
    """The QPY bytes are not a file of the declared shape (the message says which field)."""


@dataclass(frozen=True)
class QpyHeader:
    """The fields of a one-circuit QPY file that decide how much its reader allocates."""

    version: int
    num_qubits: int
    num_clbits: int
    num_instructions: int
    num_vars: int
    register_sizes: tuple[int, ...]


def _unpack(fmt: struct.Struct, raw: bytes, at: int, what: str) -> tuple:
    if at < 0 or at + fmt.size > len(raw):
        raise QpyHeaderError(f"{what} runs past the end of the file")
    return fmt.unpack_from(raw, at)


def _circuit_start(raw: bytes) -> tuple[int, int]:
    """(QPY version, offset of the circuit header) of a one-program file."""
    magic, version, _, _, _, programs, _ = _unpack(_FILE, raw, 0, "file header")
    if magic != b"QISKIT":
        raise QpyHeaderError("not a QPY file")
    if not MIN_VERSION <= version <= MAX_VERSION:
        raise QpyHeaderError(f"QPY version {version} (read: {MIN_VERSION} to {MAX_VERSION})")
    if programs != 1:
        raise QpyHeaderError(f"holds {programs} programs, not 1")
    at = _FILE.size
    if raw[at : at + 1] != b"q":
        raise QpyHeaderError("its program is not a circuit")
    at += 1
    if version >= 16:
        (offset,) = _unpack(_TABLE, raw, at, "program table")
        at += _TABLE.size
        if offset != at:
            raise QpyHeaderError(f"its program table points at byte {offset}, not {at}")
    return version, at


def read_qpy_header(raw: bytes) -> QpyHeader:
    """The header fields of a one-circuit QPY file, every length checked against the file.

    Raises:
        QpyHeaderError: not QPY, an unknown version, more than one program, or a length that
            runs past the end of the file.
    """
    version, at = _circuit_start(raw)
    fields = _unpack(_HEADER, raw, at, "circuit header")
    name_size, _, phase_size, qubits, clbits, meta_size, n_regs, n_instr, n_vars = fields
    at += _HEADER.size + name_size + phase_size
    metadata = raw[at : at + meta_size]
    if at + meta_size > len(raw) or n_regs > len(raw) or n_instr > len(raw):
        raise QpyHeaderError("its header declares more than the file holds")
    if meta_size and loads_json(metadata, "planner.qpy metadata", QpyHeaderError) != {}:
        raise QpyHeaderError("its circuit carries metadata; the planner's template has none")
    at += meta_size
    sizes = []
    for _ in range(n_regs):
        _, _, size, reg_name, _ = _unpack(_REGISTER, raw, at, "register table")
        at += _REGISTER.size + reg_name + 8 * size
        if at > len(raw):
            raise QpyHeaderError("a register declares more bits than the file holds")
        sizes.append(size)
    return QpyHeader(version, qubits, clbits, n_instr, n_vars, tuple(sizes))
