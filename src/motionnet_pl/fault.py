"""Moved: this path works for one release with a DeprecationWarning; the code lives in
``motionnet_pl.data.sampler``, ``motionnet_pl.tracking.runs``, ``motionnet_pl.tracking.store``,
``motionnet_pl.training.checkpointing``, ``motionnet_pl.training.guards``."""

from motionnet_pl.utils.moved import moved_names

__getattr__ = moved_names(
    __name__,
    {
        "AtomicModelCheckpoint": "motionnet_pl.training.checkpointing",
        "JOB_KEY_FILE": "motionnet_pl.training.checkpointing",
        "LAST_NAME": "motionnet_pl.training.checkpointing",
        "NonFiniteLossError": "motionnet_pl.training.guards",
        "NonFiniteLossGuard": "motionnet_pl.training.guards",
        "RNGStateCallback": "motionnet_pl.training.guards",
        "RUN_ID_FILE": "motionnet_pl.training.checkpointing",
        "ResumableDataLoader": "motionnet_pl.data.sampler",
        "ResumableRandomSampler": "motionnet_pl.data.sampler",
        "ResumedRunLogger": "motionnet_pl.tracking.runs",
        "SQLITE_TIMEOUT_S": "motionnet_pl.tracking.store",
        "checkpoint_dirs": "motionnet_pl.training.checkpointing",
        "current_job_key": "motionnet_pl.training.checkpointing",
        "default_seed": "motionnet_pl.data.sampler",
        "find_last_checkpoint": "motionnet_pl.training.checkpointing",
        "job_key": "motionnet_pl.training.checkpointing",
        "log_params_resumed": "motionnet_pl.tracking.runs",
        "prepare_tracking_store": "motionnet_pl.tracking.store",
        "record_failure": "motionnet_pl.tracking.runs",
        "resolve_resume": "motionnet_pl.training.checkpointing",
        "sqlite_path": "motionnet_pl.tracking.store",
        "sqlite_uri_with_timeout": "motionnet_pl.tracking.store",
        "write_run_id": "motionnet_pl.training.checkpointing",
    },
)
