"""The forest guard: which observation inputs silence which motor actions.

The spiking network's guard population (:class:`~qnm_hw.hardware.neuromorphic.spec.GuardSpec`)
is hardware: a few LIF neurons driven directly by inputs, each inhibiting one output. *Which*
inputs and outputs is the agent's knowledge of the forest (its observation layout and action
set), so it is built here and handed to the network (``NetworkSpec.random(..., guard=...)`` or
:meth:`~qnm_hw.hardware.neuromorphic.spec.NetworkSpec.with_guard`).
"""

from __future__ import annotations

import numpy as np

from qnm_hw.core.errors import ValidationError
from qnm_hw.env.layout import (
    DIRECTION_ACTIONS,
    DIRECTIONS,
    N_ACTIONS,
    OBS_DIM,
    OBS_LAYOUT,
    view_layout,
)
from qnm_hw.hardware.neuromorphic.spec import GuardSpec


def guard_for(
    n_in: int,
    n_out: int,
    attach: bool | None = None,
    *,
    population: int = 1,
    value_group: bool = False,
    velocity_threshold: float = 0.9,
    fields: tuple[str, ...] | None = None,
) -> GuardSpec | None:
    """The forest guard for a network of this shape, or None.

    Args:
        n_in: Input width.
        n_out: Actions (readout groups).
        attach: True/False to force; None = when the inputs start with the observation (or
            with ``fields`` of it) and the outputs are the actions (``n_in`` at least that wide
            and ``n_out == N_ACTIONS``).
        population: Output neurons per action (see :func:`default_guard`).
        value_group: The network has a dueling value group (never inhibited).
        velocity_threshold: See :func:`default_guard` (:func:`safe_speed_threshold` gives the
            forest's).
        fields: The observation fields the inputs begin with (None: the whole observation);
            see :func:`default_guard`.
    """
    layout = OBS_LAYOUT if fields is None else view_layout(fields)
    width = OBS_DIM if fields is None else max(s.stop for s in layout.values())
    use = (n_in >= width and n_out == N_ACTIONS) if attach is None else attach
    if not use:
        return None
    return default_guard(
        n_in,
        n_out,
        population=population,
        value_group=value_group,
        velocity_threshold=velocity_threshold,
        fields=fields,
    )


def safe_speed_threshold(v_max: int, v_safe: int) -> float:
    """The guard's velocity threshold that blocks every move that would exceed ``v_safe``.

    Repeating a move while moving that way at speed s >= 1 speeds up to ``min(s + 1, v_max)``;
    it is blocked once s >= ``v_safe`` (the normalised velocity ``s / v_max`` is then at least
    ``v_safe / v_max``; the threshold sits half a speed step below). Why not only with an
    obstacle in sight: the forest counts a velocity violation when the UAV *ends* the step
    faster than ``v_safe`` with an obstacle within its sensor radius ahead, and a fast move
    brings cells beyond the current view into it. At the paper preset (3 trained seeds, 10
    evaluation episodes each) 95% of the trained hybrid's violations were such velocity ones,
    with the shield that blocked speeding only where an obstacle was already in sight. A guard
    that must hold for every forest consistent with the observation (a shield under partial
    observability, Carr et al. 2023, "Safe RL via Shielding under Partial Observability")
    cannot let the UAV speed past ``v_safe`` at all.

    Args:
        v_max: The velocity limit, cells per step.
        v_safe: The safe speed, ``1 <= v_safe <= v_max``.

    Raises:
        ValidationError: ``v_safe`` outside ``[1, v_max]``.
    """
    if not 1 <= v_safe <= v_max:
        raise ValidationError(f"v_safe must lie in [1, v_max={v_max}], got {v_safe}")
    return (v_safe - 0.5) / v_max


def _input_layout(n_in: int, fields: tuple[str, ...] | None) -> dict[str, slice]:
    """Where the guard's fields sit in inputs that begin with ``fields`` of the observation."""
    layout = OBS_LAYOUT if fields is None else view_layout(fields)
    width = max(s.stop for s in layout.values())
    if n_in < width:
        raise ValidationError(
            f"default_guard needs inputs that start with the {width}-wide observation "
            f"(OBS_LAYOUT{'' if fields is None else ' fields ' + ', '.join(layout)}), got "
            f"n_in={n_in}; pass guard=None for other inputs"
        )
    lacking = [k for k in ("obstacle_proximity", "nofly_proximity", "velocity") if k not in layout]
    if lacking:
        raise ValidationError(
            f"default_guard reads {', '.join(lacking)}, which the inputs' fields lack; add them "
            "to the fields or pass guard=None"
        )
    return layout


def default_guard(
    n_in: int,
    n_out: int = N_ACTIONS,
    *,
    proximity_threshold: float = 0.6,
    velocity_threshold: float = 0.9,
    gain: float = 1000.0,
    population: int = 1,
    value_group: bool = False,
    fields: tuple[str, ...] | None = None,
) -> GuardSpec:
    """The guard for inputs that begin with the ``forest_uav_v0`` observation (OBS_LAYOUT).

    With ``fields``, the inputs begin with only those fields of it, in OBS_FIELDS order
    (:func:`qnm_hw.env.layout.view_layout`: the hybrid's observation split); they must include
    the three the guard reads (obstacle and no-fly proximity, velocity).

    Eighteen guard neurons: for each direction ``k`` of DIRECTIONS, one driven by
    ``obstacle_proximity[k]``, one by ``nofly_proximity[k]`` and one by the velocity component
    along that direction (``+v`` for x+/y+/z+, ``-v`` for x-/y-/z-); each inhibits the output of
    action ``DIRECTION_ACTIONS[k]``. A neuron fires when its input exceeds its threshold:
    ``J = gain * (u - threshold) + 1``. Proximity is ``1 - d/(r+1)``, so the default 0.6 blocks a
    move into an adjacent cell (d = 1) for sensor radius r >= 2; the default velocity threshold
    0.9 blocks accelerating further at 90% of v_max (the hybrid and VDN+SNN pass
    :func:`safe_speed_threshold`: no speeding past ``v_safe``). With gain 1000 a neuron fires
    in the first step once its input is 0.02 above threshold, before any hidden-layer spike
    can reach the output.

    The inhibitory weights here are placeholders (-1); :meth:`NetworkSpec.with_guard` sizes them
    to the output weights they must overpower.

    Args:
        n_in: Input width; the first OBS_DIM inputs must be the observation (or its
            ``fields``).
        n_out: Output width (the 9 actions of ACTIONS).
        proximity_threshold: Proximity above which a move in that direction is blocked.
        velocity_threshold: Normalised velocity above which accelerating further is blocked.
        gain: Guard neuron gain (steepness of the threshold).
        population: Output neurons per action (the readout groups); a guard neuron inhibits
            every neuron of its action's group.
        value_group: Add rows (all zero) for the dueling readout's value group: the guard
            vetoes actions, never the state value.
        fields: The observation fields the inputs begin with (None: all of OBS_LAYOUT).

    Raises:
        ValidationError: inputs narrower than the observation (or its ``fields``), ``fields``
            without one the guard reads, or ``n_out`` too small for the direction actions.
    """
    layout = _input_layout(n_in, fields)
    if n_out <= max(DIRECTION_ACTIONS):
        raise ValidationError(f"default_guard needs n_out > {max(DIRECTION_ACTIONS)}, got {n_out}")
    if not (0.0 < proximity_threshold < 1.0 and 0.0 < velocity_threshold < 1.0):
        raise ValidationError("guard thresholds must lie in (0, 1)")
    obst = layout["obstacle_proximity"].start
    nofly = layout["nofly_proximity"].start
    vel = layout["velocity"].start
    rows, thresholds, targets, labels = [], [], [], []
    for k, name in enumerate(DIRECTIONS):
        for source, index, sign, thr in (
            ("obstacle", obst + k, 1.0, proximity_threshold),
            ("nofly", nofly + k, 1.0, proximity_threshold),
            # DIRECTIONS alternate +/- per axis: x+, x-, y+, y-, z+, z-.
            ("velocity", vel + k // 2, 1.0 if k % 2 == 0 else -1.0, velocity_threshold),
        ):
            row = np.zeros(n_in, dtype=np.float32)
            row[index] = sign
            rows.append(row)
            thresholds.append(thr)
            targets.append(DIRECTION_ACTIONS[k])
            labels.append(f"{source}:{name}")
    n_guard = len(rows)
    g = np.full(n_guard, gain, dtype=np.float32)
    bias = (1.0 - g * np.asarray(thresholds, dtype=np.float32)).astype(np.float32)
    w_out = np.zeros((n_out, n_guard), dtype=np.float32)
    w_out[np.asarray(targets), np.arange(n_guard)] = -1.0
    if value_group:
        w_out = np.vstack([w_out, np.zeros((1, n_guard), dtype=np.float32)])
    w_out = np.repeat(w_out, population, axis=0)  # action a -> the neurons of group a
    return GuardSpec(np.stack(rows), g, bias, w_out, tuple(labels))
