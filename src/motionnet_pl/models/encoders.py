"""Moved: this path works for one release with a DeprecationWarning; the code lives in
``motionnet_pl.models.backbones.encoders``."""

from motionnet_pl.utils.moved import moved_names

__getattr__ = moved_names(
    __name__,
    {
        "InputAdapter": "motionnet_pl.models.backbones.encoders",
        "PillarEncoder": "motionnet_pl.models.backbones.encoders",
        "VoxelEncoder": "motionnet_pl.models.backbones.encoders",
    },
)
