"""TorchRL, the PyTorch RL library, takes the environment as it is through its PettingZoo wrapper.

TorchRL stacks every info into tensors, so infos must be numbers (the violation is an int of
bits) with the same keys at every step. ``check_env_specs`` runs a rollout and checks every
tensor against the specs TorchRL derived from the env; the second test replays TorchRL's actions
on the raw env and gets the same observations, rewards and costs.
"""

import numpy as np
import pytest
import torch

from qnm_hw.env import forest_uav_v0 as F

pettingzoo_lib = pytest.importorskip("torchrl.envs.libs.pettingzoo")
env_utils = pytest.importorskip("torchrl.envs.utils")

# TorchRL 0.15 warns that it was tested against PettingZoo 1.24.3; we run 1.25.
pytestmark = pytest.mark.filterwarnings("ignore:PettingZoo in TorchRL is tested:UserWarning")

KW = {**{k: v for k, v in F.TINY_KWARGS.items() if k != "max_cycles"}, "n_agents": 3}


def wrap(max_cycles: int):
    env = F.parallel_env(max_cycles=max_cycles, **KW)
    return env, pettingzoo_lib.PettingZooWrapper(
        env, categorical_actions=True, done_on_any=False, return_state=True
    )


def test_check_env_specs_passes():
    _, wrapped = wrap(6)
    env_utils.check_env_specs(wrapped, seed=0)


def test_a_torchrl_rollout_is_the_raw_envs_episode():
    raw, wrapped = wrap(6)
    wrapped.set_seed(5)
    td = wrapped.rollout(6)  # to truncation: the last step's infos are flat too
    assert td.batch_size == torch.Size([6])
    group = td["uav"]
    actions = group["action"].numpy()  # [T, n]
    # Replay on a fresh raw env driven as TorchRL drives it: set_seed resets with the seed,
    # rollout resets again (the env's generator goes on), then the same actions.
    ref = F.parallel_env(max_cycles=6, **KW)
    ref.reset(seed=5)
    first, _ = ref.reset()
    assert np.array_equal(group["observation"][0].numpy(), np.stack(list(first.values())))
    for t in range(6):
        obs, rew, _, _, infos = ref.step(dict(zip(ref.possible_agents, actions[t], strict=True)))
        nxt = td["next", "uav"]
        assert np.allclose(nxt["observation"][t].numpy(), np.stack(list(obs.values())))
        assert np.allclose(nxt["reward"][t, :, 0].numpy(), list(rew.values()))
        costs = [i["cost"] for i in infos.values()]
        codes = [i["violation"] for i in infos.values()]
        assert np.array_equal(nxt["info", "cost"][t].numpy(), costs)
        assert np.array_equal(nxt["info", "violation"][t].numpy(), codes)
    assert td["next", "truncated"][-1].all()
