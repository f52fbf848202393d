"""VDN+SNN acts on the chosen --neuro backend, as the hybrid does."""

import numpy as np

from qnm_hw.algorithms.vdn_snn import VDNSNN
from qnm_hw.hardware.neuromorphic.nengo_cpu import NengoBackend
from qnm_hw.hardware.neuromorphic.torch_lif import TorchLIFBackend
from qnm_hw.runs.driver import env_spec, make_env, run_episode
from qnm_hw.testing.conformance import tiny_config


def _greedy_episode(neuro: str):
    cfg = tiny_config("vdn-snn", neuro={"backend": neuro})
    env = make_env(cfg)
    algo = VDNSNN(cfg, env_spec(env))
    try:
        res = run_episode(env, algo, seed=4, episode=0, explore=False, learn=False, record=True)
        return algo.nbackend, res
    finally:
        algo.close()
        env.close()


def test_rollouts_run_on_the_configured_backend():
    nengo, on_nengo = _greedy_episode("nengo-cpu")
    torch_lif, on_torch = _greedy_episode("torch-lif")
    assert isinstance(nengo, NengoBackend) and isinstance(torch_lif, TorchLIFBackend)
    # Nengo and the torch twin agree spike for spike, so the decisions are the same ...
    np.testing.assert_array_equal(on_nengo.trace["actions"], on_torch.trace["actions"])
    np.testing.assert_allclose(on_nengo.trace["q_values"], on_torch.trace["q_values"], atol=1e-5)
    # ... and each backend's decision latency is reported.
    assert on_nengo.metrics["neuro_latency_ms"] > 0 and on_torch.metrics["neuro_latency_ms"] > 0


def test_its_network_and_readout_are_the_hybrids():
    """Population-coded output and the dueling value group, from the same [neuro] settings."""
    for neuro, out_neurons in (({}, (9 + 1) * 8), ({"population": 1, "dueling": False}, 9)):
        cfg = tiny_config("vdn-snn", neuro={"backend": "torch-lif", **neuro})
        env = make_env(cfg)
        algo = VDNSNN(cfg, env_spec(env))
        try:
            spec = algo.agent.spec
            assert spec.population == cfg.neuro.population
            assert spec.value_group == cfg.neuro.dueling
            assert spec.w_out.shape[0] == out_neurons
            q = algo.act(np.zeros((algo.n, algo.spec.obs_dim), np.float32), explore=False)
            assert q.trace["q_values"].shape == (algo.n, 9)
        finally:
            algo.close()
            env.close()
