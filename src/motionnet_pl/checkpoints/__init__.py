"""Moved: this path works for one release with a DeprecationWarning; the code lives in
``motionnet_pl.checkpoints.loader``."""

from motionnet_pl.utils.moved import moved_names

__getattr__ = moved_names(
    __name__,
    {
        "CONFIG_KEY": "motionnet_pl.checkpoints.loader",
        "CheckpointError": "motionnet_pl.checkpoints.loader",
        "DATA_KEYS": "motionnet_pl.checkpoints.loader",
        "LoadedNetwork": "motionnet_pl.checkpoints.loader",
        "WORLD_KEYS": "motionnet_pl.checkpoints.loader",
        "apply_checkpoint_config": "motionnet_pl.checkpoints.loader",
        "checkpoint_config": "motionnet_pl.checkpoints.loader",
        "describe_mismatch": "motionnet_pl.checkpoints.loader",
        "load_network": "motionnet_pl.checkpoints.loader",
        "load_weights": "motionnet_pl.checkpoints.loader",
        "read_checkpoint": "motionnet_pl.checkpoints.loader",
    },
)
