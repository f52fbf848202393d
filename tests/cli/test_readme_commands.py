"""Every ``qnm-hw`` command line in README.md and docs/ is one the CLI accepts.

Each documented line is read out of its code span or block, its synopsis notation expanded
(``A | B`` alternatives, ``[optional]`` parts, ``run|train`` command alternatives) and its
placeholders (``DIR``, ``NAME``, ``X``...) filled with a value of the option's type, then
parsed by the real command (click's own parser: the command, every flag and every value's
type and range). A documented flag the CLI lost, renamed or retyped fails here. The lines that
finish in seconds are also run for real; the rest run, on tiny settings, as the
command-by-backend matrix's cells (``tests/cli/matrix.py``).
"""

from __future__ import annotations

import re
import shlex
from typing import Any

import pytest
import typer

from tests.cli.matrix import commands
from tests.conftest import ROOT

#: Lines that only say "some command" (no flags to check).
GENERIC = {"...", "COMMAND --help"}
#: Documented lines that run in seconds here, run for real.
RUN_AS_IS = {"--version", "backends", "backends --json", "show-config"}


def documents() -> list:
    docs = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
    return [d for d in docs if d.exists()]


def documented_lines() -> list[str]:
    """The text after ``qnm-hw`` of every command line in a code span or a shell block."""
    found = []
    for doc in documents():
        text = doc.read_text(encoding="utf-8")
        blocks = re.findall(r"```(?:sh|bash|console)\n(.*?)```", text, flags=re.S)
        prose = re.sub(r"```.*?```", "", text, flags=re.S)
        spans = [m.group(1) for m in re.finditer(r"(?<!`)`([^`]+)`(?!`)", prose)]
        lines = [ln for b in blocks for ln in b.splitlines()] + spans
        for chunk in lines:
            m = re.match(r"\s*(?:\$ )?(?:\.venv/bin/)?qnm-hw (.*)", chunk, flags=re.S)
            if m is None:
                continue
            line = " ".join(m.group(1).split("#")[0].split())
            if line and line not in GENERIC:
                found.append(line)
    return sorted(set(found))


def _alternatives(line: str) -> list[str]:
    """``calibrate --quantum X | --neuro Y [--job J]`` -> one line per top-level alternative."""
    line = line.replace("\\|", "|")
    first, *rest = line.split(" ", 1)
    heads = first.split("|")
    tail = rest[0] if rest else ""
    parts, depth, cur = [], 0, ""
    for ch in tail:  # split on a " | " outside brackets
        depth += ch == "["
        depth -= ch == "]"
        cur += ch
        if depth == 0 and cur.endswith(" | "):
            parts.append(cur[:-3])
            cur = ""
    parts.append(cur)
    return [f"{h} {p}".strip() for h in heads for p in parts]


def _bracket_choices(line: str) -> list[str]:
    """``[--bundle B | --preset P]`` -> one line per choice inside the brackets."""
    m = re.search(r"\[([^\[\]]* \| [^\[\]]*)\]", line)
    if m is None:
        return [line]
    out = []
    for choice in m.group(1).split(" | "):
        out += _bracket_choices(line[: m.start()] + f"[{choice}]" + line[m.end() :])
    return out


def _expanded(line: str) -> list[str]:
    """Optional parts kept (first choice of ``a|b``), ``[flags]`` and a trailing ``...`` dropped.

    A ``...`` standing for an option's value (``--algos ...``) becomes a placeholder.
    """
    out = []
    alts = [b for a in _alternatives(line.replace("\\|", "|")) for b in _bracket_choices(a)]
    for alt in alts:
        alt = re.sub(r"\[(flags|\.\.\.)\]", "", alt)
        alt = re.sub(r"\[([^\]]*)\]", r"\1", alt)
        alt = re.sub(r"([^\s|]+)(\|[^\s|]+)+", r"\1", alt)
        tokens = alt.split()
        kept = [
            "X" if t == "..." else t
            for i, t in enumerate(tokens)
            if t != "..." or (i > 0 and tokens[i - 1].startswith("--") and i + 1 < len(tokens))
        ]
        out.append(" ".join(kept))
    return out


def _fill(command: Any, args: list[str]) -> list[str]:
    """Placeholders (upper-case words) replaced by a value of their option's type."""
    options = {o: p for p in command.params for o in p.opts}
    filled = []
    for i, token in enumerate(args):
        if re.fullmatch(r"[A-Z][A-Z_]*", token) and i > 0 and args[i - 1] in options:
            described = getattr(options[args[i - 1]], "type_descriptor", None)
            numeric = getattr(described, "annotation", None) in (int, float, int | None)
            token = "1" if numeric else "x"
        filled.append(token)
    return filled


def invocations() -> list[tuple[str, list[str]]]:
    """``(documented line, argv)`` for every expansion of every documented line."""
    out = []
    for line in documented_lines():
        for alt in _expanded(line):
            out.append((line, shlex.split(alt)))
    return out


def test_the_docs_document_every_command():
    named = {argv[0] for _, argv in invocations() if argv}
    missing = set(commands()) - named
    assert not missing, f"commands no document shows: {sorted(missing)}"


@pytest.mark.parametrize(("line", "argv"), invocations(), ids=lambda v: str(v)[:60])
def test_a_documented_command_line_parses(line, argv):
    if argv == ["--version"]:
        return
    command = commands().get(argv[0])
    assert command is not None, f"documented `qnm-hw {line}`: no command {argv[0]!r}"
    try:
        command.make_context(argv[0], _fill(command, argv[1:]), resilient_parsing=False)
    except typer.TyperException as err:  # typer's click: NoSuchOption, BadParameter...
        pytest.fail(f"documented `qnm-hw {line}` does not parse: {err.format_message()}")


@pytest.mark.parametrize("line", sorted(RUN_AS_IS))
def test_a_documented_quick_command_runs(cli, line):
    documented = {" ".join(argv) for _, argv in invocations()}
    assert line in documented, f"`qnm-hw {line}` is no longer documented"
    result = cli(*shlex.split(line))
    assert result.code == 0, result.stderr
    assert result.stdout.strip()
