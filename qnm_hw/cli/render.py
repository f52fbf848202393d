"""How each command's result reads on the terminal: one renderer per result type.

A command builds its result as one of the :class:`Result` types below and hands it to
:func:`show`; each type renders itself (:meth:`Result.render`), so what is printed is looked up
by the result's type, never by an ``if``/``elif`` over kinds of result. This module only
formats: it reads no files, runs nothing, and imports no command (the import contracts in
pyproject.toml say so).
"""

from __future__ import annotations

import abc
from collections.abc import Iterator
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rich.console import Console, RenderableType
from rich.table import Table

if TYPE_CHECKING:  # annotations only: these layers are imported when a command runs
    from qnm_hw.calibration.jobs import CalibrationRun
    from qnm_hw.evaluation.port import PortResult
    from qnm_hw.hardware.neuromorphic.spec import NetworkSpec


def console() -> Console:
    """The console results print on."""
    # soft_wrap: a long path printed off a terminal stays on one line, whole for copying.
    return Console(stderr=False, highlight=False, soft_wrap=True)


def wide_console() -> Console:
    """A console at least 140 columns wide, for the tables with many columns."""
    return Console(width=max(140, Console().width))


@dataclass(frozen=True)
class Wide:
    """A renderable printed on :func:`wide_console`."""

    item: RenderableType


class Result(abc.ABC):
    """A command's result: it knows how it reads on the terminal."""

    @abc.abstractmethod
    def render(self) -> Iterator[RenderableType | Wide]:
        """What to print, in order."""


def show(result: Result) -> None:
    """Print ``result`` with its own renderer."""
    for item in result.render():
        if isinstance(item, Wide):
            wide_console().print(item.item)
        else:
            console().print(item)


def progress_stats(m: dict[str, float]) -> str:
    """The progress bar's line for an episode's metrics (empty before the first)."""
    if "return" not in m:
        return ""
    return (
        f"return {m['return']:.2f}  coverage {m['coverage']:.3f}  "
        f"violations {m['violation_rate']:.3f}/step"
    )


@dataclass(frozen=True)
class Line(Result):
    """One line of text (``report: PATH``, ``bundle: PATH``...)."""

    text: str

    def render(self) -> Iterator[RenderableType | Wide]:
        """The line."""
        yield self.text


#: The final evaluation's metrics a run's summary lists, in order (those the run has).
SUMMARY_METRICS = (
    "return",
    "coverage",
    "violation_rate",
    "collisions",
    "kl",
    "spike_entropy",
    "state_diversity",
    "mutual_info",
    "failovers",
)


@dataclass(frozen=True)
class RunSummary(Result):
    """A trained run's final evaluation (the means report.md lists) and its folder.

    Attributes:
        run_dir: The run.
        final: The final evaluation's per-episode means.
        episodes: How many episodes they average (0: no final evaluation, nothing printed).
        after: The training episode it followed.
        warning: The failover warning, if the final evaluation was mostly the prior's.
    """

    run_dir: Path
    final: dict[str, float]
    episodes: int
    after: int
    warning: str | None

    def render(self) -> Iterator[RenderableType | Wide]:
        """The table of means, the warning, the run folder."""
        if not self.episodes:
            return
        n, after = self.episodes, self.after
        episodes = f"{n} episode{'s' if n > 1 else ''}"
        table = Table(title=f"final evaluation, mean of {episodes} after training episode {after}")
        table.add_column("metric")
        table.add_column("value")
        for key in SUMMARY_METRICS:
            if key in self.final:
                table.add_row(key, f"{self.final[key]:.4g}")
        yield table
        if self.warning:
            yield self.warning
        yield f"run folder: {self.run_dir}"


@dataclass(frozen=True)
class Evaluation(Result):
    """The episodes of ``qnm-hw evaluate`` (written to ``path``)."""

    run_dir: Path
    path: Path
    rows: list[dict[str, float]]

    def render(self) -> Iterator[RenderableType | Wide]:
        """One row per evaluation episode."""
        table = Table(title=f"evaluation of {self.run_dir} ({self.path.name})")
        keys = ("eval_episode", "return", "coverage", "violation_rate", "collisions", "failovers")
        for key in keys:
            table.add_column(key)
        for row in self.rows:
            table.add_row(*(f"{row.get(k, float('nan')):.4g}" for k in keys))
        yield table


def profile_file(source: str) -> str:
    """Where a profile was read from: ``shipped/NAME.toml``, or a path (relative when under .)."""
    path = Path(source)
    shipped = Path(str(resources.files("qnm_hw") / "profiles"))
    if path.parent == shipped:
        return f"shipped/{path.name}"
    try:
        return str(path.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


@dataclass(frozen=True)
class Backends(Result):
    """Every backend profile (rows as ``qnm-hw backends --json`` prints them)."""

    rows: list[dict[str, Any]]

    def render(self) -> Iterator[RenderableType | Wide]:
        """One row per profile: name, kind, whether it runs here, its file, why not."""
        table = Table(title="qnm-hw backends")
        for col in ("name", "kind", "runs here", "profile file", "notes"):
            table.add_column(col)
        for row in self.rows:
            ok = "[green]yes[/green]" if row["available"] else "[red]no[/red]"
            file = profile_file(row["source"])
            table.add_row(row["name"], row["kind"], ok, file, row["reason"] or row["description"])
        yield Wide(table)


def job_table(spec: Any) -> Table:
    """A job's :class:`~qnm_hw.calibration.base.JobTable` as a rich table."""
    table = Table(title=spec.title)
    for i, col in enumerate(spec.columns):
        numeric = i < len(spec.columns) - 1
        table.add_column(col, justify="right" if numeric else "left", no_wrap=True)
    for r, row in enumerate(spec.rows):
        cells = [f"[bold]{c}[/bold]" if (r, k) in spec.bold else c for k, c in enumerate(row)]
        table.add_row(*cells)
    return table


@dataclass(frozen=True)
class Calibration(Result):
    """A calibration's record: each job's own summary and table, the jobs kept from before."""

    done: CalibrationRun

    def render(self) -> Iterator[RenderableType | Wide]:
        """The jobs' summaries, their tables, and which runs use the record."""
        done = self.done
        table = Table(title=f"calibration record {done.path}")
        table.add_column("job")
        table.add_column("result")
        for job, result in done.ran:
            table.add_row(job.name, job.summary(result))
        ran = {job.name for job, _ in done.ran}
        for name, entry in done.record.jobs.entries().items():
            if name not in ran:
                table.add_row(name, f"kept from {entry.created}")
        yield table
        for job, result in done.ran:
            extra = job.table(result)
            if extra is not None:
                yield job_table(extra)
        if done.next_runs_use_it:
            yield (
                f"the next runs on {done.record.backend} use this record (unless given "
                "--calibration FILE)"
            )
        elif done.record.kind == "quantum":
            yield f"apply it to a run with --calibration {done.path}"


def readout_groups(spec: NetworkSpec) -> str:
    """How the output neurons read out: '9 actions x 8 + a value group of 8'."""
    groups = f"{spec.n_actions} actions x {spec.population}"
    return groups + (f" + a value group of {spec.population}" if spec.value_group else "")


@dataclass(frozen=True)
class Exported(Result):
    """A bundle ``qnm-hw export`` wrote and loaded back.

    Attributes:
        path: The bundle.
        spec: Its network.
        n_obs: The network's observation inputs (the rest are the plan's features).
        n_qubits: The planner circuit's qubits.
        n_angles: Its gate angles.
        n_params: Its trainable parameters.
        flavour: The NIR flavour of network.nir.
        reader: The reader that flavour is for.
    """

    path: Path
    spec: NetworkSpec
    n_obs: int
    n_qubits: int
    n_angles: int
    n_params: int
    flavour: str
    reader: str

    def render(self) -> Iterator[RenderableType | Wide]:
        """The bundle's path, its network, planner and NIR flavour in words."""
        spec = self.spec
        yield (
            f"bundle: {self.path}\n"
            f"  network {spec.n_in}-{spec.n_hidden}-{spec.n_out}: {spec.n_in} inputs = "
            f"{self.n_obs} observation values + {spec.n_in - self.n_obs} features of the chosen "
            f"plan, {spec.n_hidden} hidden LIF neurons, {spec.n_out} output LIF neurons "
            f"({readout_groups(spec)})\n"
            f"  planner {self.n_qubits} qubits x {self.n_angles} gate angles: "
            f"one angle per gate, set from the observation and {self.n_params} trainable "
            "parameters (angles = J(o) theta)\n"
            f"  network.nir: NIR flavour {self.flavour}, for {self.reader}"
        )


@dataclass(frozen=True)
class PortChecks(Result):
    """A port check's checks and verdict."""

    result: PortResult

    def render(self) -> Iterator[RenderableType | Wide]:
        """The checks as a table, then the verdict line."""
        r = self.result.report
        table = Table(title=f"port check {r['target']['quantum']} + {r['target']['neuro']}")
        for column in ("check", "value", "threshold", "ok"):
            table.add_column(column)
        for name, c in r["checks"].items():
            value = "n/a" if c["value"] is None else f"{c['value']:.4g}"
            ok = "n/a" if c["ok"] is None else ("yes" if c["ok"] else "no")
            table.add_row(name, value, f"{c['threshold']:.4g}", ok)
        yield table
        yield f"verdict: {self.result.verdict}; report: {self.result.markdown_path}"


@dataclass(frozen=True)
class Evidence(Result):
    """The evidence-of-learning rows (written to ``path``)."""

    rows: list[dict[str, Any]]
    path: Path

    def render(self) -> Iterator[RenderableType | Wide]:
        """One row per policy."""
        table = Table(title=f"evidence of learning ({self.path})")
        for key in self.rows[0]:
            table.add_column(key)
        for r in self.rows:
            table.add_row(*(f"{v:.3f}" if isinstance(v, float) else str(v) for v in r.values()))
        yield table


@dataclass(frozen=True)
class Comparison(Result):
    """A comparison's IQM of every algorithm and metric (the CIs are in compare.md)."""

    result: dict[str, Any]
    seeds: int
    folder: Path
    metrics: Any

    def render(self) -> Iterator[RenderableType | Wide]:
        """The IQM table, then where the summary and figure are."""
        md = self.folder / "compare.md"
        table = Table(title=f"IQM over {self.seeds} seeds (95% CIs in {md})")
        table.add_column("algorithm")
        for m in self.metrics:
            table.add_column(m.key)
        for algo in self.result["algos"]:
            cells = []
            for m in self.metrics:
                s = self.result["summaries"][m.key][algo]
                cells.append("n/a" if s is None else f"{s['iqm']:.4g}")
            table.add_row(algo, *cells)
        yield Wide(table)
        yield f"summary: {self.folder / 'compare.md'}  figure: {self.folder / 'compare.png'}"


def _mean(s: dict[str, Any] | None) -> str:
    return "n/a" if s is None or s.get("mean") is None else f"{s['mean']:.4g}"


@dataclass(frozen=True)
class Robustness(Result):
    """A robustness study's conditions, and where its files are."""

    result: dict[str, Any]
    paths: dict[str, Path]

    def render(self) -> Iterator[RenderableType | Wide]:
        """Every condition's return, drop, violation rate, deviation (or why it did not run)."""
        result = self.result
        table = Table(title=f"robustness of {result['algo']} ({result['episodes']} episodes each)")
        for col in ("condition", "return", "drop", "violation rate", "deviation"):
            table.add_column(col)
        nom = result["nominal"]["summary"]
        table.add_row("nominal", _mean(nom["return"]), "", _mean(nom["violation_rate"]), "")
        for sw in result["sweeps"]:
            for c in sw["conditions"]:
                if c["status"] != "ok":
                    table.add_row(c["label"], f"{c['status']}: {c['reason']}", "", "", "")
                    continue
                m = c["summary"]
                cells = (m["return"], m["return_drop"], m["violation_rate"], m["policy_deviation"])
                table.add_row(c["label"], *(_mean(x) for x in cells))
        yield Wide(table)
        p = self.paths
        yield f"summary: {p['md']}  figure: {p['png']}  numbers: {p['json']}"
