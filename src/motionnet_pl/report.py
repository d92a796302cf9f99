"""Moved: this path works for one release with a DeprecationWarning; the code lives in
``motionnet_pl.tracking.report``."""

from motionnet_pl.utils.moved import moved_names

__getattr__ = moved_names(
    __name__,
    {
        "ERROR_KEYS": "motionnet_pl.tracking.report",
        "METRIC_KEYS": "motionnet_pl.tracking.report",
        "NAN": "motionnet_pl.tracking.report",
        "PAPER_SUFFIX": "motionnet_pl.tracking.report",
        "PAPER_TABLE1": "motionnet_pl.tracking.report",
        "child_runs": "motionnet_pl.tracking.report",
        "latest_parent": "motionnet_pl.tracking.report",
        "main": "motionnet_pl.tracking.report",
        "paper_row_for": "motionnet_pl.tracking.report",
        "report_sweep": "motionnet_pl.tracking.report",
        "run_metrics": "motionnet_pl.tracking.report",
        "sweep_rows": "motionnet_pl.tracking.report",
        "write_chart": "motionnet_pl.tracking.report",
        "write_csv": "motionnet_pl.tracking.report",
        "write_report": "motionnet_pl.tracking.report",
    },
)
