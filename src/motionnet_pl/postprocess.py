"""Moved: this path works for one release with a DeprecationWarning; the code lives in
``motionnet_pl.models.postprocess``."""

from motionnet_pl.utils.moved import moved_names

__getattr__ = moved_names(
    __name__,
    {
        "suppress_jitter": "motionnet_pl.models.postprocess",
    },
)
