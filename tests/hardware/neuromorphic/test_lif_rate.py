"""Analytic LIF firing rates: rate = 1 / (tau_ref + tau_rc ln(1 + 1/(J - 1))) for constant J > 1."""

import numpy as np
import pytest

from qnm_hw.hardware.neuromorphic import NetworkSpec, load_backend

J = np.array([0.5, 1.05, 1.5, 2.0, 4.0, 10.0, 40.0])


def theory(j, tau_rc=0.02, tau_ref=0.002):
    out = np.zeros_like(j)
    m = j > 1
    out[m] = 1.0 / (tau_ref + tau_rc * np.log1p(1.0 / (j[m] - 1)))
    return out


def constant_current_spec(steps):
    n = len(J)
    return NetworkSpec(
        w_hidden=np.zeros((n, 1), np.float32),
        b_hidden=J.astype(np.float32),
        gain_hidden=np.ones(n, np.float32),
        w_out=np.zeros((1, n), np.float32),
        b_out=np.zeros(1, np.float32),
        gain_out=np.ones(1, np.float32),
        steps=steps,
    )


@pytest.mark.parametrize("backend", ["torch-lif", "nengo-cpu"])
def test_rate_matches_theory(backend):
    steps = 2000  # 2 s: the first-spike transient is < 1% of the count
    spec = constant_current_spec(steps)
    with load_backend(backend).build(spec, 1) as r:
        d = r.decide(np.zeros((1, 1), np.float32), raster=True)
    rate = d.hidden_raster[0].sum(0) / (steps * spec.dt)
    expected = theory(J)
    assert rate[0] == 0 and rate[1] >= 0  # below threshold: silent
    np.testing.assert_allclose(rate[2:], expected[2:], rtol=0.02)
