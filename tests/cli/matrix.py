"""The command-by-backend matrix: every CLI command on every backend profile it accepts.

Both axes come from the registries, never from a list kept here: the commands are the ones
the typer app registers (with the flags click parses for them), the profiles the ones
:func:`qnm_hw.core.registry.list_profiles` finds, the calibration jobs the ones
``qnm-hw calibrate --job all`` runs. A command that takes ``--quantum`` and/or ``--neuro``
(or acts on a run, a bundle or a config that names both) gets one cell per profile of each
kind it takes, each paired with the fast reference of the other kind (``aer-statevector``,
``torch-lif``); a command that takes no backend gets one cell. What a cell runs is its
command's recipe below; a new command has none, so its cell fails until one is written, and a
new profile or job joins every recipe without an edit.

Cells of a profile that cannot run here are skipped with the backend's ``availability()``
reason. The fast tier runs every command at the reference pair and every profile through
``train``, ``calibrate`` and ``show-config`` (``run`` is ``train`` and a report drawn from the
run's files, the same on every backend), and ``port`` onto the targets no port test covers
(:data:`FAST_PORTS`); the slow tier the rest, and the cells that cost a minute or more (IBM's
local mode, jobs at their shipped sizes, ``evidence``).
The number of cells run and skipped is printed at the end of the suite (``tests/conftest.py``).
"""

from __future__ import annotations

import functools
import json
import shutil
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import tomli_w
import typer.main

from qnm_hw.calibration.registry import jobs_of, load_job
from qnm_hw.cli.app import app
from qnm_hw.core.errors import ConfigError
from qnm_hw.core.registry import Profile, availability, list_profiles
from tests.conftest import CliResult, run_cli
from tests.runs.conftest import TINY_TOML

REFERENCE = {"quantum": "aer-statevector", "neuromorphic": "torch-lif"}
#: Implementations whose every run costs a minute or more here (local mode rebuilds FakeTorino).
SLOW_PROFILES = {"ibm-local"}
#: Commands that train a preset whole (no tiny config flag).
SLOW_COMMANDS = {"evidence"}
#: Commands whose cells on every profile are in the fast tier (each exercises the backend).
FAST_ON_EVERY_PROFILE = {"train", "calibrate", "show-config"}
#: ``port`` cells in the fast tier beyond the reference: a target family that
#: tests/evaluation/port/test_port.py does not port onto in the fast tier (it ports onto
#: aer-noisy, ibm-fake and nengo-cpu): the Loihi emulator (its fit goes through loihi-twin)
#: and one NIR flavour; the other profiles' ports run in ``make test-slow``.
FAST_PORTS = {"loihi-emu", "nir-cubalif"}
#: Commands that act on a run, bundle or config folder naming both backends.
ON_A_RUN = {"resume", "report", "export", "compare", "robustness"}

#: The runs' tiny config: the main job's tests' (tests/runs/conftest.py), shorter, no demos.
TINY_RUN = (
    TINY_TOML.replace("max_cycles = 20", "max_cycles = 8")
    .replace("demo_episodes = 1", "demo_episodes = 0")
    .replace("pretrain_updates = 10", "pretrain_updates = 0")
)

#: Small settings per shipped job (a job not named here runs at its shipped size).
TINY_JOBS = {
    "readout": {"shots": 200, "correlated_qubits": [[0, 1]]},
    "gates": {"shots": 200, "single_qubit_lengths": [0, 16, 64], "two_qubit_lengths": [0, 2, 4]},
    "mitigation": {"shot_budgets": [200], "repetitions": 2, "qaoa_instances": 1},
    "quantization": {
        "batch": 10,
        "hidden_factors": [1.0],
        "guard_factors": [1.0],
        "observations": {"episodes": 1, "max_cycles": 10, "max_rows": 20},
    },
    "timing": {"decisions": 3, "n_agents": 2, "observations": {"max_cycles": 10}},
}


@dataclass(frozen=True)
class Cell:
    """One (command, backend pair[, job]) invocation."""

    command: str
    quantum: str | None = None
    neuro: str | None = None
    job: str | None = None  # calibrate: a job name, "all", or "" for no --job
    kind: str | None = None  # which profile of the pair the cell is about

    @property
    def profile(self) -> str | None:
        return {"quantum": self.quantum, "neuromorphic": self.neuro}.get(self.kind or "")

    @property
    def id(self) -> str:
        parts = [self.command, self.profile or "-"]
        if self.job is not None:
            parts.append(self.job or "default")
        return ":".join(parts)

    @property
    def slow(self) -> bool:
        """In the slow tier: a minute or more, or a profile already covered by a fast cell.

        The fast tier covers every command at the reference pair, every profile through
        ``train``, ``calibrate`` and ``show-config``, and ``port`` onto :data:`FAST_PORTS`; the
        other cells on the other profiles (5-28 s each here) run in ``make test-slow``.
        """
        if self.command in SLOW_COMMANDS or self.profile in SLOW_PROFILES:
            return True
        if self.command == "calibrate" and self.job in ("all", ""):
            # Shipped sizes: the quantum jobs take minutes, the Loihi quantization grid ~1 min.
            return self.kind == "quantum" or _implementation(self.profile) == "nengo-loihi"
        at_reference = self.profile is None or self.profile in REFERENCE.values()
        fast_port = self.command == "port" and self.profile in FAST_PORTS
        return not (at_reference or fast_port or self.command in FAST_ON_EVERY_PROFILE)


def commands() -> dict[str, Any]:
    """The CLI's commands, as click parses them."""
    return dict(typer.main.get_command(app).commands)


def flags(command: Any) -> set[str]:
    return {opt for p in command.params for opt in p.opts}


def profiles() -> dict[str, Profile]:
    return {p.name: p for p in list_profiles()}


def _implementation(name: str | None) -> str | None:
    return profiles()[name].implementation if name in profiles() else None


def backend_kinds(name: str, command: Any) -> list[str]:
    """The profile kinds a command takes (its flags, or the run/config it acts on)."""
    if name in ON_A_RUN:
        return ["quantum", "neuromorphic"]
    given = flags(command)
    return [k for k, f in (("quantum", "--quantum"), ("neuromorphic", "--neuro")) if f in given]


def _pairs(kinds: list[str]) -> list[tuple[str | None, str | None, str | None]]:
    """``(quantum, neuro, kind)`` for each profile of each kind, the other kind's reference."""
    if not kinds:
        return [(None, None, None)]
    out, seen = [], set()
    for p in sorted(profiles().values(), key=lambda p: (p.kind, p.name)):
        if p.kind not in kinds:
            continue
        q = p.name if p.kind == "quantum" else REFERENCE["quantum"]
        n = p.name if p.kind == "neuromorphic" else REFERENCE["neuromorphic"]
        if len(kinds) == 1 or (q, n) not in seen:  # the reference pair once
            out.append((q, n, p.kind))
        seen.add((q, n))
    return out


def cells() -> list[Cell]:
    """Every cell of the matrix, generated from the registries."""
    out = []
    for name, command in commands().items():
        for q, n, kind in _pairs(backend_kinds(name, command)):
            if name != "calibrate":
                out.append(Cell(name, q, n, kind=kind))
                continue
            jobs = [j.name for j in jobs_of(kind)]
            for job in (*jobs, "all", ""):
                out.append(Cell(name, q, n, job=job, kind=kind))
    return out


def unavailable(cell: Cell) -> str | None:
    """Why a cell cannot run here (its profiles' ``availability()`` reason), or None."""
    for name in (cell.quantum, cell.neuro):
        if name is None:
            continue
        avail = availability(profiles()[name])
        if not avail.ok:
            return f"{name}: {avail.reason}"
    return None


class Runs:
    """Tiny trained runs and bundles per backend pair, trained once per test process."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self._runs: dict[tuple[str, str], Path] = {}
        self._results: dict[tuple[str, str], CliResult] = {}

    def config(self, quantum: str, neuro: str) -> Path:
        path = self.root / f"tiny-{quantum}-{neuro}.toml"
        if not path.exists():
            path.write_text(TINY_RUN.format(quantum=quantum, neuro=neuro, episodes=2))
        return path

    def trained(self, quantum: str, neuro: str) -> tuple[Path, CliResult]:
        key = (quantum, neuro)
        if key not in self._runs:
            out = self.root / f"run-{quantum}-{neuro}"
            cfg = str(self.config(quantum, neuro))
            self._results[key] = run_cli("train", "--config", cfg, "--out", str(out))
            self._runs[key] = out
        return self._runs[key], self._results[key]

    def copy_of_run(self, quantum: str, neuro: str, into: Path) -> Path:
        run, result = self.trained(quantum, neuro)
        assert result.code == 0, result.stderr[-2000:]
        return Path(shutil.copytree(run, into / "run"))

    def bundle(self) -> Path:
        """A bundle exported from the reference pair's run (what `port` cells port)."""
        out = self.root / "bundle"
        if not out.exists():
            run, _ = self.trained(REFERENCE["quantum"], REFERENCE["neuromorphic"])
            result = run_cli("export", "--run", str(run), "--out", str(out))
            assert result.code == 0, result.stderr[-2000:]
        return out


def tiny_job(name: str, folder: Path) -> Path:
    """The shipped job ``name`` with :data:`TINY_JOBS`' settings, as a job file."""
    job = load_job(name)
    settings = dict(job.given)
    for key, value in TINY_JOBS.get(name, {}).items():
        settings[key] = {**settings.get(key, {}), **value} if isinstance(value, dict) else value
    path = folder / f"{name}.toml"
    path.write_text(tomli_w.dumps({"name": name, "kind": job.job.kind, "settings": settings}))
    return path


Check = Callable[[CliResult, Path], None]


def _ok(*files: str) -> Check:
    def check(result: CliResult, folder: Path) -> None:
        assert result.code == 0, (result.code, result.stderr[-3000:])
        assert "Traceback" not in result.stderr
        for f in files:
            assert (folder / f).exists(), f"{f} missing after exit 0"

    return check


def _refused(needle: str) -> Check:
    def check(result: CliResult, folder: Path) -> None:
        assert result.code == 2, (result.code, result.stderr[-3000:])
        lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
        assert needle in lines[-1] and "Traceback" not in result.stderr, result.stderr

    return check


def recipe(cell: Cell, tmp: Path, runs: Runs) -> tuple[list[str], Check]:
    """The invocation of ``cell`` (in folder ``tmp``) and what its result must show."""
    make = RECIPES.get(cell.command)
    assert make is not None, (
        f"the CLI has a command {cell.command!r} that the matrix has no recipe for: add one to "
        "tests/cli/matrix.py RECIPES"
    )
    return make(cell, tmp, runs)


def _backends(cell: Cell, tmp: Path, runs: Runs):
    def check(result: CliResult, folder: Path) -> None:
        _ok()(result, folder)
        listed = {p["name"] for p in json.loads(result.stdout)}
        assert listed == set(profiles()), listed

    return ["backends", "--json"], check


def _show_config(cell: Cell, tmp: Path, runs: Runs):
    cfg = runs.config(cell.quantum, cell.neuro)

    def check(result: CliResult, folder: Path) -> None:
        _ok()(result, folder)
        shown = tomllib.loads(result.stdout)
        assert (shown["quantum"]["backend"], shown["neuro"]["backend"]) == (
            cell.quantum,
            cell.neuro,
        )

    return ["show-config", "--config", str(cfg), "--episodes", "1"], check


def _run_or_train(cell: Cell, tmp: Path, runs: Runs):
    cfg = str(runs.config(cell.quantum, cell.neuro))
    files = ["run/config.toml", "run/metrics.csv", "run/checkpoints/LATEST"]
    if cell.command == "run":
        files.append("run/report.md")
    args = [cell.command, "--config", cfg, "--episodes", "1", "--out", str(tmp / "run")]
    return args, _ok(*files)


def _evaluate(cell: Cell, tmp: Path, runs: Runs):
    run = runs.copy_of_run(REFERENCE["quantum"], REFERENCE["neuromorphic"], tmp)
    args = ["evaluate", "--run", str(run), "--quantum", cell.quantum, "--neuro", cell.neuro]
    return [*args, "--episodes", "1"], _ok("run/evaluations")


def _resume(cell: Cell, tmp: Path, runs: Runs):
    run = runs.copy_of_run(cell.quantum, cell.neuro, tmp)
    first = sorted(p.name for p in (run / "checkpoints").iterdir() if p.is_dir())[0]

    def check(result: CliResult, folder: Path) -> None:
        _ok("run/checkpoints/LATEST")(result, folder)
        rows = (run / "metrics.csv").read_text().strip().splitlines()
        assert len(rows) == 3, rows  # header + both episodes, the second trained again

    return ["resume", "--run", str(run), "--checkpoint", first], check


def _report(cell: Cell, tmp: Path, runs: Runs):
    run = runs.copy_of_run(cell.quantum, cell.neuro, tmp)
    return ["report", "--run", str(run)], _ok("run/report.md")


def _export(cell: Cell, tmp: Path, runs: Runs):
    run = runs.copy_of_run(cell.quantum, cell.neuro, tmp)
    return ["export", "--run", str(run), "--out", str(tmp / "bundle")], _ok("bundle/manifest.json")


def _port(cell: Cell, tmp: Path, runs: Runs):
    args = ["port", "--bundle", str(runs.bundle()), "--quantum", cell.quantum]
    args += ["--neuro", cell.neuro, "--episodes", "1", "--out", str(tmp / "port")]
    # The command's promise, not a tiny policy's quality: thresholds that any port meets.
    args += ["--min-agreement", "0", "--max-violation-increase", "1", "--max-plan-tvd", "1"]
    return args, _ok("port/port_report.md", "port/port_report.json", "port/validation.json")


def _calibrate(cell: Cell, tmp: Path, runs: Runs):
    flag = "--quantum" if cell.kind == "quantum" else "--neuro"
    args = ["calibrate", flag, cell.profile, "--out", str(tmp / "record.json")]
    if cell.job:
        args += ["--job", cell.job if cell.job == "all" else str(tiny_job(cell.job, tmp))]
    if cell.job == "quantization" and _implementation(cell.profile) != "nengo-loihi":
        return args, _refused("applies to nengo-loihi profiles")
    if cell.kind == "quantum" and _ideal(cell.profile):
        return args, _refused("nothing to calibrate")
    return args, _ok("record.json")


@functools.cache
def _ideal(name: str) -> bool:
    """Whether a quantum profile is an ideal device, which calibrate refuses by design."""
    from qnm_hw.hardware.quantum import load_backend

    backend = load_backend(name, use_profile_calibration=False)
    try:
        backend.device_truth.record_fields()
    except ConfigError:
        return True
    finally:
        backend.close()
    return False


def _evidence(cell: Cell, tmp: Path, runs: Runs):
    args = ["evidence", "--seeds", "1", "--eval-episodes", "1", "--out", str(tmp / "evidence")]
    return args, _ok("evidence")


def _compare(cell: Cell, tmp: Path, runs: Runs):
    cfg = str(runs.config(cell.quantum, cell.neuro))
    args = ["compare", "--algos", "random,hybrid", "--seeds", "1", "--config", cfg]
    args += ["--episodes", "1", "--eval-episodes", "1", "--executor", "sequential"]
    files = ["cmp/compare.json", "cmp/compare.md", "cmp/results.jsonl"]
    return [*args, "--out", str(tmp / "cmp")], _ok(*files)


def _robustness(cell: Cell, tmp: Path, runs: Runs):
    run = runs.copy_of_run(cell.quantum, cell.neuro, tmp)
    # One perturbation of every target: observations, an attack, transitions, both backends.
    specs = ["obs-noise:0.1", "adversarial:0.05", "actuator-noise:0.2", "quantum-outage:3"]
    specs += ["weight-noise:0.2"]

    def check(result: CliResult, folder: Path) -> None:
        _ok("rob/robustness.json", "rob/robustness.md", "rob/robustness.png")(result, folder)
        saved = json.loads((folder / "rob" / "robustness.json").read_text())
        status = {c["label"]: c["status"] for sw in saved["sweeps"] for c in sw["conditions"]}
        # The run's algorithm is the hybrid (the tiny config's preset): attacked through its
        # policy's scores on every backend pair (the network's twin of each backend's dynamics).
        assert set(status.values()) == {"ok"}, status

    args = ["robustness", "--run", str(run), "--episodes", "1", "--out", str(tmp / "rob")]
    return [*args, *(f"--perturb={s}" for s in specs)], check


#: How each command is invoked on tiny settings (keyed by the CLI's own command names).
RECIPES = {
    "backends": _backends,
    "show-config": _show_config,
    "run": _run_or_train,
    "train": _run_or_train,
    "evaluate": _evaluate,
    "resume": _resume,
    "report": _report,
    "export": _export,
    "port": _port,
    "calibrate": _calibrate,
    "evidence": _evidence,
    "compare": _compare,
    "robustness": _robustness,
}


#: Cells run and skipped in this process (summed over workers at the end of the suite).
TALLY: dict[str, int] = {"run": 0, "skipped": 0}


def params(belongs: Callable[[Cell], bool]) -> list:
    """The pytest parameters of the cells ``belongs`` picks, the costly ones marked slow."""
    import pytest

    return [
        pytest.param(c, id=c.id, marks=[pytest.mark.slow] if c.slow else [])
        for c in cells()
        if belongs(c)
    ]


def run_cell(cell: Cell, tmp: Path, runs: Runs) -> None:
    """Run one cell: skip it with its reason where it cannot run here, else check it."""
    import pytest

    reason = unavailable(cell)
    if reason is not None:
        TALLY["skipped"] += 1
        pytest.skip(reason)
    TALLY["run"] += 1
    args, check = recipe(cell, tmp, runs)
    check(run_cli(*args, cwd=tmp), tmp)


def on_a_run(cell: Cell) -> bool:
    """Cells that act on a trained run or its bundle (they share the trained runs)."""
    return cell.command in {"evaluate", "resume", "report", "export", "port", "robustness"}
