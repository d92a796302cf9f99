# @package _global_
# A tiny end-to-end run for tests: three short synthetic scenes, a 64 x 64 grid, one batch.
defaults:
  - override /trainer: cpu

data:
  synthetic:
    num_scenes: 3
    duration_s: 3.5
  grid:
    x_range: [-8.0, 8.0]
    y_range: [-8.0, 8.0]
  batch_size: 1
  workers: 1

trainer:
  max_epochs: 1
  limit_train_batches: 2
  limit_val_batches: 2
  limit_test_batches: 3
  log_every_n_steps: 1
  enable_progress_bar: false

metrics:
  border: 2

logger:
  experiment_name: motionnet-smoke
