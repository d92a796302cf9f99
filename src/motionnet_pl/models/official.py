"""Moved: this path works for one release with a DeprecationWarning; the code lives in
``motionnet_pl.checkpoints.official``."""

from motionnet_pl.utils.moved import moved_names

__getattr__ = moved_names(
    __name__,
    {
        "DATA_PARALLEL_PREFIX": "motionnet_pl.checkpoints.official",
        "MGDA_KEYS": "motionnet_pl.checkpoints.official",
        "OfficialCheckpointError": "motionnet_pl.checkpoints.official",
        "STATE_DICT_KEY": "motionnet_pl.checkpoints.official",
        "build_official_architecture": "motionnet_pl.checkpoints.official",
        "is_official_checkpoint": "motionnet_pl.checkpoints.official",
        "load_official_checkpoint": "motionnet_pl.checkpoints.official",
        "official_key_map": "motionnet_pl.checkpoints.official",
        "official_module_names": "motionnet_pl.checkpoints.official",
        "save_official_checkpoint": "motionnet_pl.checkpoints.official",
    },
)
