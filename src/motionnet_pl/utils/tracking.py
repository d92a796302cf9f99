"""Moved: this path works for one release with a DeprecationWarning; the code lives in
``motionnet_pl.tracking.loggers``, ``motionnet_pl.tracking.model``,
``motionnet_pl.tracking.runs``, ``motionnet_pl.tracking.store``."""

from motionnet_pl.utils.moved import moved_names

__getattr__ = moved_names(
    __name__,
    {
        "DEFAULT_TABLE": "motionnet_pl.tracking.runs",
        "MLFLOW_SETTINGS": "motionnet_pl.tracking.loggers",
        "PARENT_RUN_ENV": "motionnet_pl.tracking.runs",
        "PARENT_RUN_FILE": "motionnet_pl.tracking.runs",
        "PackedMotionNet": "motionnet_pl.tracking.model",
        "TRACKING_URI_ENV": "motionnet_pl.tracking.store",
        "TrackingError": "motionnet_pl.tracking.store",
        "check_logger_config": "motionnet_pl.tracking.loggers",
        "check_tracking_uri": "motionnet_pl.tracking.store",
        "config_tags": "motionnet_pl.tracking.runs",
        "data_fingerprint": "motionnet_pl.tracking.runs",
        "git_commit": "motionnet_pl.tracking.runs",
        "is_mlflow_logger_class": "motionnet_pl.tracking.loggers",
        "is_rank_zero": "motionnet_pl.tracking.runs",
        "job_overrides": "motionnet_pl.tracking.runs",
        "job_tags": "motionnet_pl.tracking.runs",
        "log_artifact": "motionnet_pl.tracking.runs",
        "log_config": "motionnet_pl.tracking.runs",
        "log_figure_artifact": "motionnet_pl.tracking.runs",
        "log_mlflow_model": "motionnet_pl.tracking.model",
        "log_run_metadata": "motionnet_pl.tracking.runs",
        "logger_class": "motionnet_pl.tracking.loggers",
        "logger_nodes": "motionnet_pl.tracking.loggers",
        "mlflow_logger_node": "motionnet_pl.tracking.loggers",
        "parent_run_id": "motionnet_pl.tracking.runs",
        "resolve_tracking_uri": "motionnet_pl.tracking.store",
        "row_name": "motionnet_pl.tracking.runs",
        "tracking_env_kept": "motionnet_pl.tracking.store",
        "write_table": "motionnet_pl.tracking.runs",
    },
)
