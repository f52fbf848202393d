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
from pathlib import Path
from typing import Any

import pytest
import typer

from tests.cli.matrix import commands
from tests.conftest import ROOT

#: Lines that only say "some command" (no flags to check).
GENERIC = {"...", "COMMAND --help"}
#: Documented lines that run in seconds here, run for real.
RUN_AS_IS = {"--version", "backends", "backends --json", "show-config --comments"}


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


# -- every documented line, run for real (slow tier) -------------------------------------------
#: Values that size a run, set to the least each accepts, so a line runs in seconds to a minute.
SMALLEST = {"--seeds": "1", "--episodes": "1", "--eval-episodes": "1", "--jobs": "1"}
#: Flags added where a line has none: the tiny run config of the matrix.
TINY_FLAGS = {
    "run": ("--config", "--episodes"),
    "train": ("--config", "--episodes"),
    "compare": ("--config", "--episodes", "--eval-episodes"),
    "evidence": ("--eval-episodes",),
    "evaluate": ("--episodes",),
    "port": ("--episodes",),
}


def _quantum_of(argv: list[str]) -> str:
    value = argv[argv.index("--quantum") + 1] if "--quantum" in argv else "aer-noisy"
    return value if value in ("aer-statevector", "aer-noisy", "ibm-local") else "aer-noisy"


def _value(option: str, value: str, argv: list[str], fx: dict) -> str:
    """A documented option's value as run here: fixtures for runs, bundles, files and jobs."""
    quantum = _quantum_of(argv)
    table = {
        "--run": lambda: str(fx["run"]()),
        "--bundle": lambda: str(fx["bundle"]),
        "--config": lambda: str(fx["config"]),
        "--out": lambda: (
            str(fx["tmp"] / f"out-{len(list(fx['tmp'].iterdir()))}" / "o.json")
            if value.endswith(".json")
            else str(fx["tmp"] / f"out-{len(list(fx['tmp'].iterdir()))}")
        ),
        "--calibration": lambda: str(fx["records"] / f"{quantum}.json"),
        "--checkpoint": lambda: "ep-000001",
        "--preset": lambda: value if value in ("demo", "paper") else "demo",
        "--quantum": lambda: quantum,
        "--neuro": lambda: value if re.fullmatch(r"[a-z][a-z-]+", value) else "torch-lif",
        "--algos": lambda: "random" if re.fullmatch(r"[A-Z.]+", value) else value,
        "--seed": lambda: "1",
        "--robustness": lambda: "obs-noise:0.1" if value == "SPEC" else value,
        "--perturb": lambda: "obs-noise:0.1" if value == "SPEC" else value,
        "--ablate": lambda: "fusion" if value == "LAYER" else value,
        "--flavour": lambda: "standard" if value == "NAME" else value,
        "--seed-batch": lambda: "1" if value == "S" else value,
        "--finetune-steps": lambda: "2" if value == "N" else value,
    }
    if option in SMALLEST:
        return SMALLEST[option]
    if option == "--job":  # a named job at the matrix's tiny settings; `all` as documented
        return value if value == "all" else str(fx["job"](argv, value))
    return table[option]() if option in table else value


def runnable(argv: list[str], fx: dict) -> list[str]:
    """A documented invocation with its values made real and its sizes made tiny."""
    out = [argv[0]]
    for i, token in enumerate(argv[1:], start=1):
        previous = argv[i - 1]
        is_value = previous.startswith("--") and not token.startswith("--")
        out.append(_value(previous, token, argv, fx) if is_value else token)
    for flag in TINY_FLAGS.get(argv[0], ()):
        if flag not in argv:
            out += [flag, str(fx["config"]) if flag == "--config" else SMALLEST[flag]]
    if "--calibration" in argv and "--quantum" not in argv:  # the tiny config's is ideal
        out += ["--quantum", "aer-noisy"]
    return out


def distinct_invocations() -> list[tuple[str, list[str]]]:
    """:func:`invocations` less those that differ only in a placeholder's name."""
    seen, out = set(), []
    for line, argv in invocations():
        key = tuple("X" if re.fullmatch(r"[A-Z][A-Z_]*", t) else t for t in argv)
        if key not in seen:
            seen.add(key)
            out.append((line, argv))
    return out


@pytest.mark.slow
@pytest.mark.parametrize(("line", "argv"), distinct_invocations(), ids=lambda v: str(v)[:60])
def test_a_documented_command_line_runs(line, argv, documented_fixtures, cli):
    cwd = documented_fixtures["tmp"]()  # a fresh folder: runs and comparisons default to it
    args = runnable(argv, {**documented_fixtures, "tmp": cwd})
    result = cli(*args, cwd=cwd)
    assert "Traceback" not in result.stderr, (line, args, result.stderr[-2000:])
    ok = {0, 3} if argv[0] == "port" else {0}  # 3: a port verdict that failed, still a result
    assert result.code in ok, (line, args, result.stderr[-2000:])


@pytest.fixture(scope="module")
def documented_fixtures(tmp_path_factory):
    """Tiny runs, a bundle, records and job files the documented lines are given."""
    import shutil

    from qnm_hw.hardware.records import shipped_records_dir
    from tests.cli.matrix import REFERENCE, Runs, tiny_job

    root = tmp_path_factory.mktemp("documented")
    runs = Runs(root)
    records = root / "records"
    shutil.copytree(shipped_records_dir(), records)
    counter = iter(range(10_000))

    def fresh() -> Path:
        return Path(tmp_path_factory.mktemp(f"line{next(counter)}"))

    def run_copy() -> Path:
        return runs.copy_of_run(REFERENCE["quantum"], REFERENCE["neuromorphic"], fresh())

    def job(argv: list[str], value: str) -> Path:
        neuro = "--neuro" in argv
        name = value if value in ("quantization", "timing", "readout", "gates") else None
        name = name or ("timing" if neuro else "readout")
        return tiny_job(name, fresh())

    config = runs.config(REFERENCE["quantum"], REFERENCE["neuromorphic"])
    return {
        "root": root,
        "run": run_copy,
        "bundle": runs.bundle(),
        "records": records,
        "config": config,
        "job": job,
        "tmp": fresh,
    }
