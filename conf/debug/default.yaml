# @package _global_
# What every debug config shares (`debug=<name>`, composable with any experiment: it is applied
# after the experiment). One process on the CPU, anomaly detection on, no MLflow run (no logger),
# no Static Model row and no MLflow model: a debug run checks the code path, not the numbers.
# Outputs go to runs/debug/ (task_name).
task_name: debug
logger: null
baseline_static: false
log_mlflow_model: false

trainer:
  accelerator: cpu
  devices: 1
  max_epochs: 1
  detect_anomaly: true
  enable_progress_bar: false

data:
  num_workers: 0
  persistent_workers: false
  pin_memory: false

hydra:
  job_logging:
    root:
      level: DEBUG
