# One MLflow run per job. Store: logger.tracking_uri when given; else MLFLOW_TRACKING_URI from the
# environment; else a local SQLite store under the run folder.
_target_: lightning.pytorch.loggers.MLFlowLogger
experiment_name: motionnet
run_name: ${task_name}
tracking_uri: ${oc.env:MLFLOW_TRACKING_URI,sqlite:///${paths.run_dir}/mlflow.db}
artifact_location: ${paths.run_dir}/mlartifacts
log_model: false
