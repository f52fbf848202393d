"""Shared input generators for the neuromorphic tests."""

import numpy as np

from qnm_hw.env.layout import OBS_DIM, OBS_LAYOUT


def observations(rng: np.random.Generator, n: int, n_in: int = OBS_DIM) -> np.ndarray:
    """Random observation-like inputs; proximities below the guard threshold."""
    x = rng.uniform(-1, 1, (n, n_in)).astype(np.float32)
    if n_in < OBS_DIM:
        return x
    for name in ("obstacle_proximity", "nofly_proximity", "agent_proximity"):
        sl = OBS_LAYOUT[name]
        x[:, sl] = rng.uniform(0, 0.55, (n, sl.stop - sl.start))
    vel = OBS_LAYOUT["velocity"]
    x[:, vel] = rng.uniform(-0.8, 0.8, (n, 3))
    return x


def teacher(x: np.ndarray) -> np.ndarray:
    """A decisive reference policy: move along the largest target-direction component."""
    td = x[:, OBS_LAYOUT["target_direction"]]
    ax = np.argmax(np.abs(td), axis=1)
    return 1 + 2 * ax + (td[np.arange(len(x)), ax] < 0)
