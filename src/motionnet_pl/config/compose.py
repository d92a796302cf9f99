"""Where the configs are (the wheel's ``motionnet_pl/conf`` or the checkout's ``conf/``) and
composing one outside a Hydra app."""

from __future__ import annotations

from pathlib import Path

from omegaconf import DictConfig

from motionnet_pl.config.resolvers import register_resolvers


def _conf_dir() -> str:
    """The configs: ``motionnet_pl/conf`` of an installed wheel, else ``conf/`` of the checkout."""
    package = Path(__file__).resolve().parents[1]  # motionnet_pl/
    packaged = package / "conf"
    if (packaged / "train.yaml").is_file():
        return str(packaged)
    return str(package.parents[1] / "conf")


CONF_DIR = _conf_dir()


def compose_config(config_name: str, *overrides: str) -> DictConfig:
    """The composed ``config_name`` config (``train``, ``eval``) with its hydra node, set as the
    current HydraConfig so ``${hydra:...}`` interpolations (output and sweep dirs) resolve as in
    a real job: for tests, benchmarks and notebooks."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.hydra_config import HydraConfig

    register_resolvers()  # the configs' ${grid_cells:...} and the like
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose(config_name, overrides=list(overrides), return_hydra_config=True)
    HydraConfig.instance().set_config(cfg)
    return cfg
