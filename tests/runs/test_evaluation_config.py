"""driver.evaluation_config: what an evaluation changes in a run's config, and nothing else."""

from qnm_hw.core.config import load_config
from qnm_hw.runs.driver import evaluation_config


def test_safety_off_switches_every_safety_layer_off_the_shield_included():
    config = load_config("demo")
    assert config.safety.shield and config.safety.spiking_guard  # on in the preset
    off = evaluation_config(config, safety=False)
    assert off.safety.shield is False
    assert off.safety.spiking_guard is False and off.safety.fusion is False
    assert off.safety.smoothing == 1 and off.quantum.amplitude_masking is False
    assert off.safety.delta == config.safety.delta  # the budget is not a layer
    assert evaluation_config(config) == config  # nothing asked, nothing changed


def test_backends_episodes_seed_and_world_change_only_where_asked():
    config = load_config("demo")
    ev = evaluation_config(
        config, neuro="torch-lif", episodes=7, seed=3, env_options={"world_seed": None}
    )
    assert ev.neuro.backend == "torch-lif" and ev.quantum.backend == config.quantum.backend
    assert ev.train.eval_episodes == 7 and ev.train.episodes == config.train.episodes
    assert ev.seed == 3 and ev.env.options["world_seed"] is None
    assert ev.safety == config.safety
