"""Bounded parsing of JSON and TOML: every document the platform reads goes through here.

The bytes are already bounded by the reader (:func:`qnm_hw.core.atomic.read_regular`); what
is bounded here is the nesting. Python's JSON decoder and ``tomllib`` recurse once per level,
so a small file of ``[[[[...`` ends in a ``RecursionError`` (or, in another parser, a stack
overflow). Both are one-line :class:`~qnm_hw.core.errors.UserError` here, and a document that
parses is refused when it nests deeper than :data:`MAX_DEPTH`: no file of ours nests that deep.
NaN and infinity, which JSON does not allow but Python's decoder accepts, are refused too.
"""

from __future__ import annotations

import json
import tomllib
from typing import Any

from qnm_hw.core.errors import FileFormatError, UserError

#: Deepest nesting of tables and lists accepted (the deepest file of ours nests under 10).
MAX_DEPTH = 64


def _reject_constant(name: str) -> float:
    raise ValueError(f"{name} is not a number JSON allows")


def depth(doc: Any, limit: int = MAX_DEPTH) -> int:
    """How deep ``doc`` nests (a scalar is 0), counting no further than ``limit + 1``.

    Iterative: it cannot itself run out of stack on a hostile document.
    """
    deepest, stack = 0, [(doc, 0)]
    while stack:
        node, level = stack.pop()
        if isinstance(node, dict | list):
            level += 1
            deepest = max(deepest, level)
            if level > limit:
                return level
            stack.extend((v, level) for v in (node.values() if isinstance(node, dict) else node))
    return deepest


def _check_depth(doc: Any, where: str, error: type[UserError]) -> Any:
    if depth(doc) > MAX_DEPTH:
        raise error(f"{where} nests deeper than {MAX_DEPTH} levels; refused (no file of ours does)")
    return doc


def loads_json(data: bytes | str, where: str, error: type[UserError] = FileFormatError) -> Any:
    """Parse strict JSON with bounded nesting (raises ``error``, one line, never RecursionError).

    Args:
        data: The document (bytes are decoded as UTF-8).
        where: What and where the document is, for the message ("checkpoint manifest X").
        error: The :class:`UserError` type raised.
    """
    try:
        text = data.decode("utf-8") if isinstance(data, bytes) else data
        doc = json.loads(text, parse_constant=_reject_constant)
    except RecursionError:
        raise error(f"{where} nests too deeply to be a file of ours; refused") from None
    except (UnicodeDecodeError, ValueError) as err:
        raise error(f"{where} is not valid JSON ({type(err).__name__}: {err})") from None
    return _check_depth(doc, where, error)


def loads_toml(text: str, where: str, error: type[UserError]) -> dict[str, Any]:
    """Parse TOML with bounded nesting (raises ``error``, one line, never RecursionError)."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise error(f"{where}: malformed TOML ({err}); fix the syntax") from None
    except RecursionError:
        raise error(f"{where}: TOML nested too deeply to be a file of ours; refused") from None
    return _check_depth(doc, where, error)


def loads_json_lines(
    data: bytes, where: str, error: type[UserError] = FileFormatError
) -> list[dict[str, Any]]:
    """The records of an append-only JSON-lines log; a torn last line is dropped (repaired).

    A log is rewritten whole with each record, so its last line is torn only when a copy or
    a disk cut it short: that line (no final newline, not JSON) is left out, and the next
    append rewrites the log without it. Any other line that is not a JSON object is refused:
    the log is not one of ours, and a record is never glued onto it.
    """
    lines = data.split(b"\n")
    tail = lines.pop()  # after the final newline: b"" unless the last line is torn
    out = [
        loads_json(line, f"{where} line {i + 1}", error)
        for i, line in enumerate(lines)
        if line.strip()
    ]
    if tail.strip():
        try:
            out.append(loads_json(tail, where, error))
        except UserError:
            pass  # torn: dropped
    if not all(isinstance(r, dict) for r in out):
        raise error(f"{where}: a line is not a JSON record; refused (not a log of ours)")
    return out
