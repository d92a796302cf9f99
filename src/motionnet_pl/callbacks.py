"""Moved: this path works for one release with a DeprecationWarning; the code lives in
``motionnet_pl.tracking.sweep``, ``motionnet_pl.training.callbacks``."""

from motionnet_pl.utils.moved import moved_names

__getattr__ = moved_names(
    __name__,
    {
        "BEVFigureLogger": "motionnet_pl.training.callbacks",
        "MLflowSweepCallback": "motionnet_pl.tracking.sweep",
        "check_sweep": "motionnet_pl.tracking.sweep",
        "fail_open_sweeps": "motionnet_pl.tracking.sweep",
        "tag_best_trial": "motionnet_pl.tracking.sweep",
    },
)
