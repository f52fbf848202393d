"""The fair-instrument protocol's tuning: every configuration of every tuned row on the
validation seeds, and the choice by the protocol's rule (issue 33, item 3).

Reads ``[tuning]`` and ``[seeds] validation`` of ``bench/results/protocol/fair-instrument.toml``.
For each tuned row and each of its listed configurations (the same number per row), the row is
trained on every validation seed through the comparison machinery: the configuration is written
as a run-config TOML (``ROOT/ROW/config-I/configuration.toml``), the runs are planned by
:func:`qnm_hw.evaluation.compare.runner.plan_tasks` with that file and ``first_seed`` = the
first validation seed, run by a compare executor with :func:`~qnm_hw.evaluation.compare.tasks.
run_task` (so a finished run is reused, an interrupted one resumes, and a folder holding runs of
another config is refused), logged to the folder's ``results.jsonl`` and analysed into its
``compare.json``. The folder is an ordinary compare folder of that one row::

    qnm-hw compare --preset paper --config ROOT/ROW/config-I/configuration.toml \\
        --first-seed 100 --seeds 5 --algos ROW --out ROOT/ROW/config-I

reproduces it (and adds the reference rows). The reference rows ``random`` and ``prior`` are
not run here: no configuration changes them and the choice does not read them.

Choice (``select_by``): the highest mean validation return; for a row that wears a shield or a
Lagrangian (the hybrid; any ``+shield`` or ``-lag`` row), among the configurations whose mean
validation violation rate is at most delta (the protocol's constrained family), if any. A tie
goes to the earlier configuration (the source default is listed first). No choice is made for a
row until every configuration has finished on every validation seed.

Writes ``bench/results/fair/tuning.json``: every configuration, its per-seed and mean validation
numbers, the choice and why, the protocol's sha256 and the commit; once every row has its
choice, ``bench/results/fair/chosen.toml``, all choices in one run config for the reported
comparison (:func:`chosen_config`; derived rows take their parent's).

Usage: ``python -m bench.fair_tuning [--rows hybrid,qmix] [--root runs/fair-tuning]
[--executor local --jobs 2]`` (resumable: rerun the same command). Rows tuned by separate
processes (``--rows``) are joined with ``python -m bench.fair_tuning --union A.json B.json
[--out DIR]`` (:func:`union`: the same ``tuning.json`` and ``chosen.toml``, nothing trained).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from bench.fair_analysis import OUT, PROTOCOL, load_protocol
from qnm_hw.algorithms.base import SHIELD_SUFFIX
from qnm_hw.algorithms.registry import load_algorithm
from qnm_hw.core.atomic import read_text_regular, write_bytes_atomic, write_json_atomic
from qnm_hw.core.errors import UserError
from qnm_hw.core.provenance import library_versions, source_commit
from qnm_hw.evaluation.compare.executors import make_executor
from qnm_hw.evaluation.compare.runner import (
    RESULTS_FILE,
    ResultsLog,
    analyse,
    plan_tasks,
    run_metrics,
    run_record,
    split_variant,
)
from qnm_hw.evaluation.compare.tasks import check_compatible, is_finished, run_task

ROOT = Path("runs/fair-tuning")
CONFIG_FILE = "configuration.toml"
#: Every row's chosen configuration in one run-config file, for the reported comparison
#: (``qnm-hw compare --config bench/results/fair/chosen.toml --first-seed 1000 --seeds 24``).
CHOSEN_FILE = "chosen.toml"


def validation_seeds(protocol: dict[str, Any]) -> tuple[int, int]:
    """``(first_seed, count)`` of the validation seeds (a contiguous range, as compare takes)."""
    seeds = sorted(protocol["seeds"]["validation"])
    if seeds != list(range(seeds[0], seeds[0] + len(seeds))):
        raise ValueError(f"validation seeds must be contiguous for --first-seed, got {seeds}")
    return seeds[0], len(seeds)


def is_constrained(row: str) -> bool:
    """Whether ``row`` wears a shield or a Lagrangian (the rule's violation filter applies)."""
    algo = split_variant(row)[0]
    base = algo.removesuffix(SHIELD_SUFFIX)
    return (
        algo.endswith(SHIELD_SUFFIX) or base.endswith("-lag") or load_algorithm(base).shields_itself
    )


def run_configuration(
    row: str,
    overrides: dict[str, Any],
    folder: Path,
    seeds: tuple[int, int],
    *,
    preset: str | None,
    episodes: int | None = None,
    extra: dict[str, Any] | None = None,
    executor: str = "local",
    jobs: int | None = None,
    eval_episodes: int = 10,
) -> list[str]:
    """Train ``row`` with one configuration on every validation seed into ``folder``.

    Args:
        row: The tuned row.
        overrides: The configuration (a run-config table), written as ``configuration.toml``.
        folder: The configuration's compare folder.
        seeds: ``(first_seed, count)``.
        preset: The protocol's preset (tests pass a small config through ``extra``).
        episodes: Training episodes (default: the preset's).
        extra: A config table applied to every run above the configuration (tests only).
        executor: A compare executor (``local``, ``sequential``, ``ray``).
        jobs: Parallel runs.
        eval_episodes: Protocol evaluation episodes per run and world set.

    Returns:
        One line per failed run (empty when every run finished).
    """
    folder.mkdir(parents=True, exist_ok=True)
    config_file = folder / CONFIG_FILE
    write_bytes_atomic(config_file, tomli_w.dumps(overrides).encode("utf-8"))
    first, count = seeds
    tasks = plan_tasks(
        [row], count, folder, preset=preset, episodes=episodes, overrides=extra,
        config_file=config_file, first_seed=first, eval_episodes=eval_episodes,
    )  # fmt: skip
    tasks = [t for t in tasks if t.algo == row]  # the reference rows are not needed here
    for task in tasks:
        check_compatible(task)
    log = ResultsLog(folder / RESULTS_FILE)

    def finished(o: Any) -> None:
        if o.result is not None:
            log.append(run_record(o, folder))

    outcomes = make_executor(executor, jobs).map(run_task, tasks, finished)
    failed = [f"{o.task.algo} seed {o.task.seed}: {o.error}" for o in outcomes if o.error]
    if not failed:
        analyse(folder, [row], count, reference=row, first_seed=first)
    return failed


def configuration_numbers(folder: Path, row: str, seeds: tuple[int, int], episodes: int) -> dict:
    """Per-seed and mean validation return and violation rate of one configuration's runs."""
    first, count = seeds
    ret, rate, done = [], [], 0
    for k in range(first, first + count):
        run_dir = folder / "runs" / row / f"seed-{k}"
        if run_dir.is_dir() and is_finished(run_dir, episodes):
            m = run_metrics(run_dir)
            done += 1
        else:
            m = {"return": math.nan, "violation_rate": math.nan}
        ret.append(m["return"])
        rate.append(m["violation_rate"])
    complete = done == count and all(math.isfinite(v) for v in ret + rate)
    return {
        "seeds": list(range(first, first + count)),
        "return": ret,
        "violation_rate": rate,
        "finished": done,
        "complete": complete,
        "mean_return": float(np.mean(ret)) if complete else None,
        "mean_violation_rate": float(np.mean(rate)) if complete else None,
    }


def choose(configs: list[dict[str, Any]], constrained: bool, delta: float) -> dict[str, Any]:
    """The protocol's ``select_by``: best mean return (among those within delta, if any, for a
    constrained row); ties to the earlier configuration; none until every one is complete."""
    if not all(c["complete"] for c in configs):
        missing = [c["index"] for c in configs if not c["complete"]]
        return {"chosen": None, "why": f"incomplete: configurations {missing}"}
    pool = list(configs)
    why = "highest mean validation return"
    if constrained:
        within = [c for c in configs if c["mean_violation_rate"] <= delta]
        if within:
            pool, why = within, f"highest mean validation return among those with rate <= {delta}"
        else:
            why += f" (no configuration has mean validation violation rate <= {delta})"
    best = max(pool, key=lambda c: (c["mean_return"], -c["index"]))
    return {"chosen": best["index"], "overrides": best["overrides"], "why": why}


def tune(
    *,
    rows: list[str] | None = None,
    root: str | Path = ROOT,
    out: str | Path = OUT,
    protocol_path: str | Path = PROTOCOL,
    preset: str | None = None,
    episodes: int | None = None,
    extra: dict[str, Any] | None = None,
    executor: str = "local",
    jobs: int | None = None,
    eval_episodes: int | None = None,
) -> dict[str, Any]:
    """Run (or reuse) every configuration of every tuned row; write ``tuning.json``.

    ``preset`` and ``eval_episodes`` default to the protocol's; ``episodes``, ``extra`` and
    ``eval_episodes`` exist for tests (a tiny forest), and the record says when they were used.
    """
    protocol, sha = load_protocol(protocol_path)
    tuning = protocol["tuning"]
    preset = preset or protocol["preset"]
    test = {"episodes": episodes, "extra": extra, "eval_episodes": eval_episodes}
    eval_episodes = eval_episodes or protocol["eval_episodes"]
    seeds = validation_seeds(protocol)
    delta = next(f["delta"] for f in protocol["family"] if f["kind"] == "budget")
    result: dict[str, Any] = {
        "protocol_sha256": sha,
        "select_by": tuning["select_by"],
        "validation_seeds": list(range(seeds[0], seeds[0] + seeds[1])),
        "preset": preset,
        "test_overrides": test if any(v is not None for v in test.values()) else None,
        "provenance": {**source_commit(), "library_versions": library_versions()},
        "rows": {},
    }
    unknown = [r for r in rows or [] if r not in tuning["configurations"]]
    if unknown:
        raise ValueError(f"not tuned rows of the protocol: {unknown}; {tuning['tuned_rows']}")
    for row in rows or tuning["tuned_rows"]:
        result["rows"][row] = tune_row(
            row, tuning["configurations"][row], Path(root) / row, seeds, delta,
            preset=preset, episodes=episodes, extra=extra, executor=executor, jobs=jobs,
            eval_episodes=eval_episodes,
        )  # fmt: skip
    if all(r["chosen"] is not None for r in result["rows"].values()):
        chosen = chosen_config(result, protocol["rows"]["run"])
        write_bytes_atomic(Path(out) / CHOSEN_FILE, tomli_w.dumps(chosen).encode("utf-8"))
        result["chosen_config"] = str(Path(out) / CHOSEN_FILE)
    write_json_atomic(Path(out) / "tuning.json", result)
    return result


def tune_row(
    row: str,
    configurations: list[dict[str, Any]],
    root: Path,
    seeds: tuple[int, int],
    delta: float,
    **run: Any,
) -> dict[str, Any]:
    """Every configuration of one row, its numbers, and the choice."""
    configs = []
    for i, overrides in enumerate(configurations):
        folder = root / f"config-{i}"
        failed = run_configuration(row, overrides, folder, seeds, **run)
        tasks = plan_tasks(
            [row], 1, folder, preset=run["preset"], episodes=run["episodes"],
            overrides=run["extra"], config_file=folder / CONFIG_FILE, first_seed=seeds[0],
        )  # fmt: skip
        episodes = tasks[0].config["train"]["episodes"]
        numbers = configuration_numbers(folder, row, seeds, episodes)
        configs.append(
            {"index": i, "overrides": overrides, "folder": str(folder), "failed": failed, **numbers}
        )
    constrained = is_constrained(row)
    return {
        "constrained": constrained,
        "configurations": configs,
        **choose(configs, constrained, delta),
    }


def _merge_strict(base: dict[str, Any], over: dict[str, Any], where: str = "") -> dict[str, Any]:
    """``base`` and ``over`` merged; a key the two set to different values is an error."""
    out = dict(base)
    for key, value in over.items():
        path = f"{where}.{key}" if where else key
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge_strict(out[key], value, path)
        elif key in out and out[key] != value:
            raise ValueError(f"two chosen configurations set {path}: {out[key]!r} and {value!r}")
        else:
            out[key] = value
    return out


def chosen_config(result: dict[str, Any], run_rows: list[str]) -> dict[str, Any]:
    """One run-config table of every tuned row's chosen configuration, for the reported compare.

    Derived rows take their parent's choice: ``+shield`` and ``~`` rows read their parent's
    tables already; a ``-lag`` row reads its own ``[algorithms.NAME-lag]`` table, so the
    parent's chosen table is copied there (``run_rows``: the protocol's rows to run).

    Raises:
        ValueError: a row has no choice yet, or two choices set one key differently.
    """
    merged: dict[str, Any] = {}
    for row, r in result["rows"].items():
        if r["chosen"] is None:
            raise ValueError(f"{row} has no chosen configuration yet ({r['why']})")
        merged = _merge_strict(merged, r["overrides"])
    tables = merged.get("algorithms", {})
    for row in run_rows:
        base = split_variant(row)[0].removesuffix(SHIELD_SUFFIX)
        parent = base.removesuffix("-lag")
        if base != parent and parent in tables:
            merged = _merge_strict(merged, {"algorithms": {base: tables[parent]}})
    return merged


#: The largest tuning record :func:`main` reads for ``--union`` (a record is tens of kB).
MAX_RECORD_BYTES = 16 << 20
#: What every tuning record joined by :func:`union` must agree on, with each other and with
#: the protocol.
_SHARED = ("select_by", "validation_seeds", "preset", "test_overrides")


def _check_record(record: dict[str, Any], protocol: dict[str, Any]) -> None:
    """A tuning record :func:`union` may join: the protocol's rule, seeds and preset, and for
    each of its rows the protocol's configurations (records of earlier protocol revisions
    qualify where those are unchanged)."""
    tuning = protocol["tuning"]
    first, count = validation_seeds(protocol)
    wanted = {
        "select_by": tuning["select_by"],
        "validation_seeds": list(range(first, first + count)),
        "preset": protocol["preset"],
        "test_overrides": None,
    }
    for key, value in wanted.items():
        if record.get(key) != value:
            raise ValueError(
                f"a tuning record has {key} {record.get(key)!r}, the protocol {value!r}"
            )
    for row, r in record["rows"].items():
        tried = [c["overrides"] for c in r["configurations"]]
        if tried != tuning["configurations"].get(row):
            raise ValueError(f"{row} was tuned with other configurations than the protocol's")


def union(
    results: list[dict[str, Any]], out: str | Path = OUT, protocol_path: str | Path = PROTOCOL
) -> dict[str, Any]:
    """One ``tuning.json`` and ``chosen.toml`` from the records of processes that tuned
    disjoint rows (``--rows``), as if one process had tuned them all.

    Each record is a :func:`tune` result checked against the protocol (:func:`_check_record`);
    its provenance and protocol hash become one entry under ``sources``.

    Raises:
        ValueError: a record does not match the protocol; a row is in two records; a row has
            no choice yet (from :func:`chosen_config`).
    """
    protocol, sha = load_protocol(protocol_path)
    if not results:
        raise ValueError("no tuning records to join")
    rows: dict[str, Any] = {}
    for r in results:
        _check_record(r, protocol)
        twice = sorted(set(rows) & set(r["rows"]))
        if twice:
            raise ValueError(f"rows tuned in two records: {twice}")
        rows.update(r["rows"])
    joined: dict[str, Any] = {"protocol_sha256": sha, **{k: results[0][k] for k in _SHARED}}
    joined["sources"] = [
        {
            "rows": list(r["rows"]),
            "protocol_sha256": r["protocol_sha256"],
            "provenance": r["provenance"],
        }
        for r in results
    ]
    joined["rows"] = rows
    chosen = chosen_config(joined, protocol["rows"]["run"])
    write_bytes_atomic(Path(out) / CHOSEN_FILE, tomli_w.dumps(chosen).encode("utf-8"))
    joined["chosen_config"] = str(Path(out) / CHOSEN_FILE)
    write_json_atomic(Path(out) / "tuning.json", joined)
    return joined


def main(argv: list[str] | None = None) -> None:
    """``python -m bench.fair_tuning``."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", default=None, help="comma-separated tuned rows (default: all)")
    ap.add_argument("--root", type=Path, default=ROOT)
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--executor", default="local")
    ap.add_argument("--jobs", type=int, default=None)
    ap.add_argument(
        "--union", nargs="+", type=Path, default=None, metavar="TUNING_JSON",
        help="join these tuning records (of disjoint --rows) into --out's tuning.json and "
        "chosen.toml, training nothing",
    )  # fmt: skip
    args = ap.parse_args(argv)
    if args.union:
        try:
            records = [
                json.loads(read_text_regular(f, MAX_RECORD_BYTES, "tuning record"))
                for f in args.union
            ]
            res = union(records, out=args.out)
        except (UserError, ValueError, KeyError) as err:
            print(f"fair_tuning --union: {err}", file=sys.stderr)
            raise SystemExit(2) from None
        print(f"{len(res['rows'])} rows joined into {args.out}/tuning.json and {CHOSEN_FILE}")
        return
    rows = [r.strip() for r in args.rows.split(",")] if args.rows else None
    res = tune(rows=rows, root=args.root, out=args.out, executor=args.executor, jobs=args.jobs)
    for row, r in res["rows"].items():
        print(f"{row}: configuration {r['chosen']} ({r['why']})")


if __name__ == "__main__":
    main()
