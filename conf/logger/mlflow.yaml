# One MLflow run per job; a local SQLite store under the run folder unless tracking_uri says otherwise.
_target_: lightning.pytorch.loggers.MLFlowLogger
experiment_name: motionnet
run_name: ${task_name}
tracking_uri: sqlite:///${paths.run_dir}/mlflow.db
artifact_location: ${paths.run_dir}/mlartifacts
log_model: false
