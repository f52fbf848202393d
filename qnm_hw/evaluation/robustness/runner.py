"""All of a robustness evaluation of one run: the SPECs checked, the episodes, the three files."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from qnm_hw.core.atomic import check_output_path
from qnm_hw.evaluation.robustness.evaluate import ProgressFn, evaluate_robustness
from qnm_hw.evaluation.robustness.perturbations import DEFAULT_SPECS, parse_spec
from qnm_hw.evaluation.robustness.report import robustness_result, write_robustness
from qnm_hw.hybrid import check_decision_ablations


def robustness(
    run_dir: str | Path,
    specs: list[str] | tuple[str, ...] = DEFAULT_SPECS,
    *,
    episodes: int | None = None,
    out: str | Path | None = None,
    progress: ProgressFn | None = None,
    ablate: list[str] | tuple[str, ...] = (),
) -> tuple[dict[str, Any], dict[str, Path]]:
    """Evaluate a run under every SPEC (parsed and checked first) and write the three files.

    Args:
        run_dir: A trained run directory.
        specs: ``--perturb`` SPECs (:mod:`.perturbations`; default :data:`DEFAULT_SPECS`).
        episodes: Evaluation episodes per condition (default: the run's ``eval_episodes``).
        out: Folder of the files (default ``RUN/robustness``).
        progress: Called per episode.
        ablate: Evaluation-time ablations of the hybrid (``--ablate``; :func:`~qnm_hw.core.
            hybrid.config.check_decision_ablations`), recorded in the result.

    Returns:
        The result (robustness.json's content) and the files' paths.

    Raises:
        UserError: a bad SPEC or output folder (before anything runs), or a run that cannot
            be evaluated.
    """
    sweeps = [parse_spec(s) for s in specs]
    removed = check_decision_ablations(tuple(ablate))
    folder = Path(out) if out is not None else Path(run_dir) / "robustness"
    check_output_path(folder, folder=True, what="robustness folder")
    config, nominal, rows = evaluate_robustness(
        run_dir, sweeps, episodes=episodes, progress=progress, ablate=removed
    )
    result = robustness_result(run_dir, config, nominal, sweeps, rows, specs=list(specs))
    result["ablate"] = list(removed)
    return result, write_robustness(result, folder)
