"""A template neuromorphic backend: NIR's CubaLIF neurons integrated in plain NumPy.

Copy it, replace the runner's ``_run`` with your simulator's or chip's call, and run the
conformance kit (``examples/plugins/README.md``). A neuromorphic backend implements:

* ``build(spec, n_agents)`` -> a :class:`~qnm_hw.hardware.neuromorphic.Runner` holding
  ``n_agents`` copies of the network (start with ``self.prepare(spec, n_agents)``, which
  validates and applies the profile's dt/steps);
* the runner's ``_run(x, raster)``: one decision window from rest for inputs ``[n, n_in]``,
  returning ``(output counts [n, n_out], hidden spikes [n], guard spikes [n], raster)``; the
  base class validates inputs and decodes the counts into actions, Q values and metrics;
* ``dynamics()``: the differentiable torch model of what the backend executes, which the
  learner trains through. This one executes :class:`NIRCubaLIF` exactly (the conformance kit
  checks its spike counts against it), so it declares it; the default is Nengo's LIF.
"""

from __future__ import annotations

import numpy as np

from qnm_hw.hardware.neuromorphic import NetworkSpec, NeuromorphicBackend, Runner
from qnm_hw.hardware.neuromorphic.dynamics import Dynamics, NIRCubaLIF


class NumpyCubaLIFRunner(Runner):
    """Every agent as one batch: forward Euler, threshold 1 (folded), reset to 0."""

    def _run(self, x: np.ndarray, raster: bool):
        s, e, g = self.spec, self.spec.effective(), self.spec.guard
        f = lambda a: np.asarray(a, dtype=np.float64)  # noqa: E731
        x, kv, ki, n = f(x), s.dt / s.tau_rc, s.dt / s.tau_syn, len(x)
        u_h = x @ f(s.w_hidden).T + f(s.c_hidden)
        j_g = f(e["gain_guard"]) * (x @ f(g.w_in).T) + f(e["bias_guard"]) if g else None
        v_h, i_h = np.zeros((n, s.n_hidden)), np.zeros((n, s.n_hidden))
        v_o, i_o = np.zeros((n, s.n_out)), np.zeros((n, s.n_out))
        v_g = np.zeros((n, s.n_guard))
        c_h, c_o, c_g, rows = 0.0, 0.0, 0.0, []
        for _ in range(s.steps):
            v_h = v_h + kv * (f(e["bias_hidden"]) - v_h + f(e["gain_hidden"]) * i_h)
            i_h = i_h + ki * (u_h - i_h)
            s_h, v_h = _spike(v_h)
            drive = (s_h / s.dt) @ f(s.w_out).T + f(s.c_out)
            if g is not None:
                s_g, v_g = _spike(v_g + kv * (j_g - v_g))
                drive, c_g = drive + (s_g / s.dt) @ f(g.w_out).T, c_g + s_g
            v_o = v_o + kv * (f(e["bias_out"]) - v_o + f(e["gain_out"]) * i_o)
            i_o = i_o + ki * (drive - i_o)
            s_o, v_o = _spike(v_o)
            c_h, c_o = c_h + s_h, c_o + s_o
            rows.append(s_h > 0.5)
        hidden_raster = np.stack(rows, axis=1).astype(np.uint8) if raster else None
        guard = np.sum(c_g, axis=1) if g is not None else np.zeros(n)
        return c_o, np.sum(c_h, axis=1), guard, hidden_raster


def _spike(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    spiked = v > 1.0
    return spiked.astype(np.float64), np.where(spiked, 0.0, v)


class NumpyCubaLIFBackend(NeuromorphicBackend):
    """NIR CubaLIF in NumPy (options: the base's dt and steps overrides)."""

    def dynamics(self) -> Dynamics:
        """What this backend executes (the learner trains through it)."""
        return NIRCubaLIF()

    def build(self, spec: NetworkSpec, n_agents: int) -> Runner:
        """``n_agents`` copies of ``spec`` (nothing to compile)."""
        return NumpyCubaLIFRunner(self.prepare(spec, n_agents), n_agents, self.name)
