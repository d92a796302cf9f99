"""Moved: this path works for one release with a DeprecationWarning; the code lives in
``motionnet_pl.deploy.predict``."""

from motionnet_pl.utils.moved import moved_names

__getattr__ = moved_names(
    __name__,
    {
        "build_parser": "motionnet_pl.deploy.predict",
        "main": "motionnet_pl.deploy.predict",
        "render_gif": "motionnet_pl.deploy.predict",
        "run_scene": "motionnet_pl.deploy.predict",
        "save_predictions": "motionnet_pl.deploy.predict",
    },
)
