"""Moved: this path works for one release with a DeprecationWarning; the code lives in
``motionnet_pl.models.backbones.temporal``."""

from motionnet_pl.utils.moved import moved_names

__getattr__ = moved_names(
    __name__,
    {
        "BlockFactory": "motionnet_pl.models.backbones.temporal",
        "C3DBlock": "motionnet_pl.models.backbones.temporal",
        "CS3DBlock": "motionnet_pl.models.backbones.temporal",
        "ConvBnReLU3d": "motionnet_pl.models.backbones.temporal",
        "S3DBlock": "motionnet_pl.models.backbones.temporal",
        "TEMPORAL_BLOCKS": "motionnet_pl.models.backbones.temporal",
        "TSMBlock": "motionnet_pl.models.backbones.temporal",
        "resolve_block": "motionnet_pl.models.backbones.temporal",
        "temporal_shift": "motionnet_pl.models.backbones.temporal",
        "temporal_window_max": "motionnet_pl.models.backbones.temporal",
    },
)
