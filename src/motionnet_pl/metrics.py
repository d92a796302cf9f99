"""Moved: this path works for one release with a DeprecationWarning; the code lives in
``motionnet_pl.evaluation.metrics``, ``motionnet_pl.evaluation.table``."""

from motionnet_pl.utils.moved import moved_names

__getattr__ = moved_names(
    __name__,
    {
        "HORIZONS": "motionnet_pl.evaluation.metrics",
        "MOTION_GROUPS": "motionnet_pl.evaluation.metrics",
        "MotionNetMetrics": "motionnet_pl.evaluation.metrics",
        "SWEEP_SECONDS": "motionnet_pl.evaluation.metrics",
        "format_horizon_table": "motionnet_pl.evaluation.table",
        "format_table": "motionnet_pl.evaluation.table",
        "horizon_keys": "motionnet_pl.evaluation.metrics",
        "horizon_suffix": "motionnet_pl.evaluation.metrics",
    },
)
