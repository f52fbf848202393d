"""A batched numpy LIF window: the practical speed limit for the bench and a second reference.

Same step and order as :mod:`dynamics` (Nengo's), in float64.
"""

from __future__ import annotations

import numpy as np

from qnm_hw.hardware.neuromorphic.spec import NetworkSpec


def _lif(J, v, ref, dt, tau_rc, tau_ref, min_v):
    ref -= dt
    delta_t = np.clip(dt - ref, 0.0, dt)
    v -= (J - v) * np.expm1(-delta_t / tau_rc)
    spiked = v > 1.0
    if spiked.any():
        t_spike = dt + tau_rc * np.log1p(-(v[spiked] - 1.0) / (J[spiked] - 1.0))
        ref[spiked] = tau_ref + t_spike
    if min_v > -np.inf:
        np.maximum(v, min_v, out=v)
    v[spiked] = 0.0
    return spiked


def numpy_window(spec: NetworkSpec, x: np.ndarray, record: bool = False):
    """Run one window; returns ``(out_counts, hidden_counts, guard_counts, raster | None)``."""
    s, eff = spec, spec.effective()
    B = x.shape[0]
    a = np.exp(-s.dt / s.tau_syn)
    b = 1.0 - a
    x = np.asarray(x, dtype=np.float64)
    n_h, n_o = s.n_hidden, s.n_out
    v_h, r_h, i_h = np.zeros((B, n_h)), np.zeros((B, n_h)), np.zeros((B, n_h))
    v_o, r_o, i_o = np.zeros((B, n_o)), np.zeros((B, n_o)), np.zeros((B, n_o))
    u_h = b * (x @ s.w_hidden.T.astype(np.float64) + s.c_hidden)
    w_o_t = (b / s.dt) * s.w_out.T.astype(np.float64)
    c_o = b * s.c_out.astype(np.float64)
    g = s.guard
    if g is not None:
        v_g, r_g = np.zeros((B, g.n_guard)), np.zeros((B, g.n_guard))
        j_g = eff["gain_guard"] * (x @ g.w_in.T.astype(np.float64)) + eff["bias_guard"]
        w_go_t = (b / s.dt) * g.w_out.T.astype(np.float64)
        cnt_g = np.zeros((B, g.n_guard))
    cnt_h, cnt_o = np.zeros((B, n_h)), np.zeros((B, n_o))
    raster = np.zeros((B, s.steps, n_h), dtype=np.uint8) if record else None
    k = (s.dt, s.tau_rc, s.tau_ref, s.min_voltage)
    for t in range(s.steps):
        sp_h = _lif(eff["gain_hidden"] * i_h + eff["bias_hidden"], v_h, r_h, *k)
        sp_o = _lif(eff["gain_out"] * i_o + eff["bias_out"], v_o, r_o, *k)
        drive = sp_h @ w_o_t + c_o
        if g is not None:
            sp_g = _lif(j_g, v_g, r_g, *k)
            drive += sp_g @ w_go_t
            cnt_g += sp_g
        i_h = a * i_h + u_h
        i_o = a * i_o + drive
        cnt_h += sp_h
        cnt_o += sp_o
        if record:
            raster[:, t] = sp_h
    return cnt_o, cnt_h, (cnt_g if g is not None else None), raster
