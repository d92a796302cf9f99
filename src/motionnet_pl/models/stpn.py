"""Moved: this path works for one release with a DeprecationWarning; the code lives in
``motionnet_pl.models.backbones.stpn``."""

from motionnet_pl.utils.moved import moved_names

__getattr__ = moved_names(
    __name__,
    {
        "EARLY_BLOCKS": "motionnet_pl.models.backbones.stpn",
        "FUSIONS": "motionnet_pl.models.backbones.stpn",
        "STPN": "motionnet_pl.models.backbones.stpn",
        "fusion_kernels": "motionnet_pl.models.backbones.stpn",
        "split_reduction": "motionnet_pl.models.backbones.stpn",
    },
)
