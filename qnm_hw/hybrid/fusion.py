"""Layer 4 of the hybrid, fusion: the network decides, the plan and the prior settle its ties.

:func:`fuse` is the rule, :func:`plan_actions` the plan's motor suggestion, :func:`who_decided`
the per-step shares of whose action was executed, :data:`INTERVENTION_BITS` the per-agent code
of which safety layer intervened (the decision trace's ``interventions``).
"""

from __future__ import annotations

import numpy as np

from qnm_hw.env.layout import OBS_LAYOUT
from qnm_hw.hybrid.plans import PLAN_ALT_TARGET, PLAN_CAUTION, PLAN_HEADING

#: Bits of the per-agent intervention code in the decision trace.
INTERVENTION_BITS = {
    "mask": 1,
    "guard": 2,
    "quantum_failover": 4,
    "fusion_override": 8,
    "smoothing": 16,
    "neuro_failover": 32,
    "shield": 64,
}
#: The bits of a failover (either module's decision replaced by the prior's).
FAILOVER_BITS = INTERVENTION_BITS["quantum_failover"] | INTERVENTION_BITS["neuro_failover"]
_HEADING_ACTIONS = np.array([1, 1, 3, 3, 2, 2, 4, 4])  # E, NE, N, NW, W, SW, S, SE -> x+/y+/x-/y-


def plan_actions(z: np.ndarray, obs: np.ndarray) -> np.ndarray:
    """The motor action a plan suggests: its altitude band if far off, else its heading.

    A diagonal heading suggests the move along its first axis (E/NE -> x+, N/NW -> y+, ...);
    a cautious plan with a threat in reach suggests ``evade``.
    """
    height = obs[:, OBS_LAYOUT["position"]][:, 2]
    alt_err = PLAN_ALT_TARGET[z] - height
    act = _HEADING_ACTIONS[PLAN_HEADING[z]]
    act = np.where(alt_err > 0.2, 5, np.where(alt_err < -0.2, 6, act))
    threat = np.maximum.reduce(
        [obs[:, OBS_LAYOUT[k]] for k in ("obstacle_proximity", "nofly_proximity")]
    ).max(axis=1)
    return np.where((PLAN_CAUTION[z] == 1) & (threat >= 0.75), 8, act).astype(np.int64)


def fuse(
    smoothed: np.ndarray,
    votes: tuple[np.ndarray, np.ndarray, np.ndarray],
    margin: float,
) -> np.ndarray:
    """Layer 4: the network decides; the plan and the prior settle only its ties.

    Where the network's top actions tie (within ``margin`` spikes) the tie goes to the plan's
    suggestion if it is among them, else to the prior's action if it is, else to the tied
    action the prior scores best; a network whose every action ties (a silent output layer)
    fails over to the prior's action. Why not a majority that overrides a decided network:
    with "plan and prior agree -> they win" the trained hybrid lost 18.6 return (95% CI [10.6,
    26.5], 3 seeds at the paper preset; that design's ``--ablate fusion`` row) to the network
    alone, and the network's own argmax was the final action in only 79% of decisions; the
    paper's fusion "dynamically weights" the modules, and a network that decided carries the
    weight.

    Args:
        smoothed: The network's smoothed action counts ``[n, n_actions]``; its action is the
            argmax (lowest index on ties), and it did not decide where its top two are within
            ``margin``.
        votes: ``(plan_a, prior_a, prior_scores)``: the plan's suggestion and the prior's
            action ``[n]``, and the prior's action scores ``[n, n_actions]``.
        margin: Spikes within which actions tie.

    Returns:
        The fused actions ``[n]``.
    """
    plan_a, prior_a, prior_scores = votes
    rows = np.arange(len(smoothed))
    tied = smoothed >= smoothed.max(axis=1, keepdims=True) - margin
    pick = np.where(tied[rows, prior_a], prior_a, np.where(tied, prior_scores, -np.inf).argmax(1))
    pick = np.where(tied[rows, plan_a], plan_a, pick)
    pick = np.where(tied.all(axis=1), prior_a, pick)
    return np.where(tied.sum(axis=1) > 1, pick, smoothed.argmax(axis=1)).astype(np.int64)


def who_decided(
    final: np.ndarray,
    neuro: np.ndarray,
    plan: np.ndarray,
    prior: np.ndarray,
    explored: np.ndarray,
    shielded: np.ndarray | None = None,
) -> dict[str, float]:
    """Shares of agents whose final action came from each source, in order of precedence.

    The shield first (it replaced the action), then a random exploration draw; then the
    spiking network's own (smoothed) argmax; then the plan's motor suggestion; then the prior
    (``neuro`` is -1 where the network was not consulted). The five shares sum to 1 (every
    final action is one of these).
    """
    shielded = np.zeros(len(final), dtype=bool) if shielded is None else shielded
    out = {"decided_shield": float(shielded.mean())}
    out["decided_explore"] = float((explored & ~shielded).mean())
    left = ~explored & ~shielded
    for name, source in (("neuro", neuro), ("plan", plan), ("prior", prior)):
        took = left & (final == source)
        out[f"decided_{name}"] = float(took.mean())
        left &= ~took
    return out
