run:
  dir: ${paths.run_dir}/${task_name}/${now:%Y-%m-%d_%H-%M-%S}
sweep:
  dir: ${paths.run_dir}/${task_name}_multirun/${now:%Y-%m-%d_%H-%M-%S}
  subdir: ${hydra.job.num}
job:
  chdir: false
callbacks:
  # A multirun is one MLflow parent run; each job's run is its child; a report at the end.
  mlflow_sweep:
    _target_: motionnet_pl.tracking.sweep.MLflowSweepCallback
    report: true
