"""The comparative evaluation: every (algorithm, seed) as a run, executors, statistics, figure.

``qnm-hw compare`` calls :func:`~qnm_hw.evaluation.compare.runner.run_comparison`; the pieces are
:mod:`~qnm_hw.evaluation.compare.tasks` (one run), :mod:`~qnm_hw.evaluation.compare.executors`
(sequential, local processes, Ray), :mod:`~qnm_hw.evaluation.compare.statistics` (IQM, bootstrap
CIs, Wilcoxon) and :mod:`~qnm_hw.evaluation.compare.figure`.
"""

from qnm_hw.evaluation.compare.runner import (
    METRICS,
    analyse,
    parse_algos,
    plan_tasks,
    run_comparison,
)

__all__ = ["METRICS", "analyse", "parse_algos", "plan_tasks", "run_comparison"]
