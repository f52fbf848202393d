"""Behavioural diversity: every agent's policy probed on the same observations (SND).

System Neural Diversity (Bettini, Shankar & Prorok 2023, "System Neural Diversity: Measuring
Behavioral Heterogeneity in Multi-Agent Learning") is the mean, over pairs of agents, of a
distance between their behaviour on the *same* observations, so differences of the states the
agents happen to be in do not count (the across-agent JS divergence of action histograms
counted them, and so does a coarse situation alphabet: the prior, one rule shared by every
agent, scored 0.205 nats of I(agent; action | situation) at the paper preset).

How it is measured here, on a greedy evaluation episode:

* The probe is a second instance of the algorithm restored from the same checkpoint, so the
  evaluated trajectory, its RNG streams and every other column are untouched.
* At every ``every``-th step, each alive agent j's observation o_j is given to every agent i:
  n calls, the observations shifted by one agent each time (row i of a call is agent i's input,
  so agent-id inputs and per-agent parameters are what they are in execution). Each call starts
  a fresh episode on the probe (``begin_episode``): a policy with memory (the hybrid's held
  plan and smoothing window) answers as at an episode's first step, with a fresh plan at o_j.
* The calls are made twice, for two independent draws a, a' of every agent's action.
  ``D_ij = 1[a_i != a_j] - (1[a_i != a'_i] + 1[a_j != a'_j]) / 2`` on o_j has expectation
  ``||pi_i(o_j) - pi_j(o_j)||^2 / 2``: 0 for agents that share one policy, however random it is
  (the hybrid draws its plans from 500 shots; random draws its actions), and the disagreement
  rate for deterministic policies (every greedy baseline and the prior). The value is the mean
  of ``D_ij`` over probed steps, alive j and i != j, in [-1, 1] per sample and >= 0 in
  expectation.
"""

from __future__ import annotations

import numpy as np

from qnm_hw.algorithms.base import Algorithm

#: Probe every ``PROBE_EVERY``-th step of an episode (the steps between are much alike).
PROBE_EVERY = 5


def excess_disagreement(first: np.ndarray, second: np.ndarray, alive: np.ndarray) -> np.ndarray:
    """``D_ij`` of one probed step, for every ordered pair (i, j) with j alive and i != j.

    Args:
        first: ``[n, n]`` actions: ``first[i, j]`` is agent i's action on agent j's observation.
        second: The same, an independent second draw.
        alive: ``[n]`` bool: whose observations are real.

    Returns:
        The pairs' ``D_ij`` values, flattened.
    """
    n = len(alive)
    own, own2 = np.diag(first), np.diag(second)
    cross = (first != own[None, :]).astype(np.float64)  # a_i(o_j) != a_j(o_j)
    self_i = (first != second).astype(np.float64)  # a_i(o_j) != a'_i(o_j)
    self_j = (own != own2).astype(np.float64)
    d = cross - 0.5 * (self_i + self_j[None, :])
    pairs = ~np.eye(n, dtype=bool) & alive[None, :]
    return d[pairs]


class DiversityProbe:
    """Collects ``D_ij`` over an episode's probed steps; :meth:`value` is its SND.

    Args:
        probe: A second instance of the evaluated algorithm, restored from the same checkpoint
            (the probe's own state is changed by probing; the evaluated one's is not).
        episode: Episode index passed to the probe's ``begin_episode`` (for schedules).
        every: Probe every ``every``-th step.
    """

    def __init__(self, probe: Algorithm, *, episode: int, every: int = PROBE_EVERY) -> None:
        self.probe = probe
        self.episode = episode
        self.every = every
        self._values: list[np.ndarray] = []
        self._step = 0

    def begin(self) -> None:
        """A new episode: forget the last one's values."""
        self._values, self._step = [], 0

    def step(self, obs: np.ndarray, alive: np.ndarray) -> None:
        """Called before each decision of the evaluated episode with its observations."""
        if self._step % self.every == 0 and alive.any():
            first, second = self._round(obs), self._round(obs)
            self._values.append(excess_disagreement(first, second, alive))
        self._step += 1

    def _round(self, obs: np.ndarray) -> np.ndarray:
        """``[n, n]``: entry (i, j) is agent i's action on agent j's observation."""
        n = len(obs)
        out = np.empty((n, n), dtype=np.int64)
        agents = np.arange(n)
        for shift in range(n):
            source = (agents + shift) % n  # agent i sees agent (i + shift)'s observation
            shifted = obs[source]
            self.probe.begin_episode(shifted, explore=False, episode=self.episode)
            out[agents, source] = self.probe.act(shifted, explore=False).actions
        return out

    def value(self) -> float:
        """The episode's SND (NaN if no step was probed)."""
        if not self._values:
            return float("nan")
        return float(np.concatenate(self._values).mean())
