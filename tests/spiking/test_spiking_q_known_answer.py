"""The spiking Q-network's Q-values are those it gave before its readout was factored out.

Known answers: :func:`answers` run at commit 0e4f615 (main before the population readout moved
to :mod:`qnm_hw.spiking.readout`), with that commit's code first on the path::

    PYTHONPATH=/path/to/checkout-at-0e4f615:. python -c \
        "from tests.spiking.test_spiking_q_known_answer import answers; print(answers())"

Two fixed networks, one per readout (dueling with a value group, population 8; plain, population
2), each on four fixed inputs. The Q-values are compared bit for bit: they are an affine map of
integer spike counts, computed element by element. The input gradients (the surrogate path the
robustness attack takes) and the readout parameters' gradients were bit-identical here too;
they are compared to 1e-6 relative, since their matrix products may sum in another order on
another CPU.
"""

from __future__ import annotations

import numpy as np
import torch

from qnm_hw.hardware.neuromorphic.spec import NetworkSpec
from qnm_hw.spiking.learner import SpikingQNetwork

#: (name, NetworkSpec.random arguments) of the two fixed networks.
CASES = {
    "dueling": dict(
        n_in=6, n_hidden=16, n_out=9, seed=11, population=8, value_group=True, steps=20,
        decode_scale=0.1, decode_offset=-0.25, value_scale=0.5,
    ),
    "plain": dict(
        n_in=6, n_hidden=16, n_out=9, seed=12, population=2, value_group=False, steps=20,
        decode_scale=0.75, decode_offset=0.5,
    ),
}  # fmt: skip


#: The readout's trainable parameters (their gradients are part of the known answer).
READOUT_PARAMS = ("offset", "log_scale", "log_value_scale")


def _inputs() -> torch.Tensor:
    return torch.from_numpy(np.random.default_rng(5).uniform(-1, 1, (4, 6)).astype(np.float32))


def _f32(t: torch.Tensor) -> list:
    """Shortest float32 reprs (exact: they parse back to the same float32)."""
    return np.vectorize(lambda v: str(np.float32(v)))(t.detach().numpy()).tolist()


def answers() -> dict[str, dict[str, list]]:
    """Per case: the Q-values, gradients of a weighted Q sum (surrogate), the decode in to_spec.

    Raises AssertionError where the surrogate pass's Q-values differ from the plain pass's (the
    surrogate changes only the backward pass).
    """
    out = {}
    for name, kw in CASES.items():
        torch.manual_seed(0)
        net = SpikingQNetwork(NetworkSpec.random(**kw))
        x = _inputs().requires_grad_(True)
        q_plain, _ = net(x, surrogate=False)
        q, _ = net(x, surrogate=True)
        weights = torch.arange(q.numel(), dtype=torch.float32).reshape(q.shape) / q.numel()
        (q * weights).sum().backward()
        readout = {n: p.grad for n, p in net.named_parameters() if n in READOUT_PARAMS}
        spec = net.to_spec()
        assert torch.equal(q, q_plain), name
        out[name] = {
            "q": _f32(q_plain),
            "grad_x": _f32(x.grad),
            **{f"grad_{n}": _f32(g) for n, g in sorted(readout.items())},
            "to_spec": [spec.decode_scale, spec.decode_offset, spec.value_scale],
        }
    return out


#: :func:`answers` at commit 0e4f615 (float32 values in their shortest exact form).
# fmt: off
KNOWN = {
    "dueling": {
        "q": [
            [6.9055557, 6.2055554, 5.9055557, 6.0055556, 6.0055556,
             6.4055557, 6.6055555, 6.1055555, 6.1055555],
            [5.561111, 6.061111, 6.161111, 5.561111, 5.461111,
             5.661111, 5.2611113, 6.361111, 5.661111],
            [7.6277776, 7.6277776, 7.1277776, 6.927778, 6.727778,
             7.827778, 7.727778, 7.0277777, 6.627778],
            [5.0833335, 5.5833335, 4.983333, 5.5833335, 5.1833334,
             5.5833335, 4.4833336, 5.6833334, 5.0833335],
        ],
        "grad_x": [
            [0.15729828, 0.5412814, -0.0774182, -0.44898975, 0.29809895, -0.119176745],
            [0.8590795, -0.47463346, -0.36969718, 0.68901247, 1.7786216, 0.3479625],
            [3.2469156, 6.731409, 2.7381382, -8.541706, 2.6594522, -3.7695725],
            [3.0038202, -2.256396, 0.70299816, 0.18340492, 5.5502524, 1.6382821],
        ],
        "grad_log_value_scale": 109.875,
        "grad_offset": 17.5,
        "to_spec": [0.09999999403953552, -0.25, 0.5],
    },
    "plain": {
        "q": [
            [1.25, 0.5, 1.25, 1.25, 0.5, 1.25, 2.0, 3.5, 2.0],
            [0.5, 0.5, 4.25, 1.25, 3.5, 3.5, 2.75, 1.25, 5.0],
            [2.0, 2.75, 3.5, 1.25, 5.75, 4.25, 2.75, 3.5, 2.75],
            [0.5, 2.75, 5.0, 4.25, 4.25, 4.25, 1.25, 2.0, 4.25],
        ],
        "grad_x": [
            [-0.055647545, 0.04764315, -0.05909432, -0.25239778, -0.09197721, -0.077290006],
            [-0.32531953, -0.23612896, -0.11462208, 0.38801584, 0.33640707, -0.21092914],
            [0.9862924, 1.8164299, 0.93962675, -0.5562772, 1.0008599, 1.5806776],
            [-0.698054, 0.7103087, 0.6933806, 0.7047744, 2.6357627, -2.8117526],
        ],
        "grad_log_scale": 44.083332,
        "grad_offset": 17.5,
        "to_spec": [0.75, 0.5, 1.0],
    },
}
# fmt: on


def test_q_values_are_bit_identical_to_mains():
    got = answers()
    for name, want in KNOWN.items():
        np.testing.assert_array_equal(
            np.array(got[name]["q"], np.float32), np.array(want["q"], np.float32), err_msg=name
        )
        assert got[name]["to_spec"] == want["to_spec"], name
        grads = [k for k in want if k.startswith("grad_")]
        assert sorted(grads) == sorted(k for k in got[name] if k.startswith("grad_")), name
        for key in grads:
            np.testing.assert_allclose(
                np.array(got[name][key], np.float32),
                np.array(want[key], np.float32),
                rtol=1e-6,
                atol=1e-9,
                err_msg=f"{name} {key}",
            )


def test_the_known_answers_depend_on_the_spike_counts():
    # every input's Q-values differ between actions (no silent network), and each readout's
    # own scale parameter is trained: the comparison above would catch a change in either
    for name, want in KNOWN.items():
        q = np.array(want["q"], np.float32)
        assert q.shape == (4, 9) and (q.max(axis=1) > q.min(axis=1)).all(), name
    assert KNOWN["dueling"]["grad_log_value_scale"] != 0 and KNOWN["plain"]["grad_log_scale"] != 0
