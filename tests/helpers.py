"""Small helpers shared by test modules."""

from __future__ import annotations

from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.core.hydra_config import HydraConfig

from motionnet_pl.train import CONF_DIR


def compose_train(*overrides: str):
    """The composed ``train`` config with its hydra node, set as the current HydraConfig so
    ``${hydra:...}`` interpolations (output and sweep dirs) resolve as in a real job."""
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose("train", overrides=list(overrides), return_hydra_config=True)
    HydraConfig.instance().set_config(cfg)
    return cfg
