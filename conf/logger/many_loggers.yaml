# MLflow (the run, its artifacts and model; logger.tracking_uri etc. as with logger=mlflow) plus
# CSV files in the job's folder. Each entry of the logger node that is itself a logger
# (a mapping with _target_) is one more logger: add `+logger.tensorboard=...` the same way.
defaults:
  - mlflow
  - csv
  - _self_
