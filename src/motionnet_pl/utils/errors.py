"""Moved: this path works for one release with a DeprecationWarning; the code lives in
``motionnet_pl.errors`` (the Hydra-app runner in ``motionnet_pl.apps``)."""

from motionnet_pl.utils.moved import moved_names

__getattr__ = moved_names(
    __name__,
    {
        "ArgumentParser": "motionnet_pl.errors",
        "EXIT_BAD_INPUT": "motionnet_pl.errors",
        "check_before_start": "motionnet_pl.apps",
        "fail": "motionnet_pl.errors",
        "friendly_errors": "motionnet_pl.errors",
        "hydra_error_types": "motionnet_pl.errors",
        "in_multirun": "motionnet_pl.errors",
        "one_line": "motionnet_pl.errors",
        "run_hydra_app": "motionnet_pl.apps",
        "user_error_types": "motionnet_pl.errors",
    },
)
