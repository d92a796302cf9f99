model_checkpoint:
  # Lightning's ModelCheckpoint, each file written to a temp name then os.replace'd (fault.py).
  _target_: motionnet_pl.training.checkpointing.AtomicModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: "epoch{epoch:03d}"
  auto_insert_metric_name: false
  monitor: val/loss
  mode: min
  save_top_k: 1
  save_last: true
  enable_version_counter: false   # step_checkpoint writes the same last.ckpt
lr_monitor:
  _target_: lightning.pytorch.callbacks.LearningRateMonitor
  logging_interval: epoch
bev_figures:
  # Ground truth and prediction side by side (the paper's Figure 5), uploaded to MLflow.
  _target_: motionnet_pl.training.callbacks.BEVFigureLogger
  out_dir: ${paths.output_dir}/figures
  num_val: 2          # figures per validation epoch (0 = off)
  num_test: 4         # figures at test (0 = off)
  every_n_epochs: 1
  arrow_stride: 4     # one motion arrow per this many cells along each axis
  dpi: 80
step_checkpoint:
  # last.ckpt every N optimizer steps (atomic), for `ckpt_path=last` after a crash or kill -9.
  _target_: motionnet_pl.training.checkpointing.AtomicModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  every_n_train_steps: 100
  save_top_k: 0
  save_last: true
  enable_version_counter: false
rng_state:
  # torch / Python RNG states in each checkpoint, restored on resume.
  _target_: motionnet_pl.training.guards.RNGStateCallback
nonfinite:
  # A NaN/inf training loss: reported with the batch's clip ids, then skip the step or stop.
  _target_: motionnet_pl.training.guards.NonFiniteLossGuard
  policy: skip          # skip | stop
  max_consecutive: 20   # skips in a row before stopping anyway
signal_checkpoint:
  # SIGTERM / SIGINT: stop at the batch end with a resumable last.ckpt, run KILLED, exit 143 / 130.
  _target_: motionnet_pl.training.signals.SignalCheckpoint
