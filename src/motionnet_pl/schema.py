"""Moved: this path works for one release with a DeprecationWarning; the code lives in
``motionnet_pl.config.schema``."""

from motionnet_pl.utils.moved import moved_names

__getattr__ = moved_names(
    __name__,
    {
        "BackboneSchema": "motionnet_pl.config.schema",
        "ConfigError": "motionnet_pl.errors",
        "DataSchema": "motionnet_pl.config.schema",
        "GROUP_SCHEMAS": "motionnet_pl.config.schema",
        "GridSchema": "motionnet_pl.config.schema",
        "HeadsSchema": "motionnet_pl.config.schema",
        "InferenceSchema": "motionnet_pl.config.schema",
        "LossSchema": "motionnet_pl.config.schema",
        "LossTermSchema": "motionnet_pl.config.schema",
        "ModelSchema": "motionnet_pl.config.schema",
        "OptimSchema": "motionnet_pl.config.schema",
        "OptimizerSchema": "motionnet_pl.config.schema",
        "SchedulerSchema": "motionnet_pl.config.schema",
        "SpeedSchema": "motionnet_pl.config.schema",
        "SyntheticSchema": "motionnet_pl.config.schema",
        "TEST_CHECKPOINTS": "motionnet_pl.config.schema",
        "estimate_memory_bytes": "motionnet_pl.config.schema",
        "machine_memory_bytes": "motionnet_pl.config.schema",
        "memory_refusal": "motionnet_pl.config.schema",
        "validate_config": "motionnet_pl.config.schema",
    },
)
