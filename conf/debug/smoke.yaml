# @package _global_
# The smoke world (as `experiment=smoke`), on top of any experiment: three short synthetic
# scenes, a 64 x 64 grid, a couple of batches per stage. `experiment=paper_table1 debug=smoke`.
# Unlike the other debug configs it keeps the experiment's logger and the table's Static row.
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
  accelerator: cpu
  devices: 1
  max_epochs: 1
  limit_train_batches: 2
  limit_val_batches: 2
  limit_test_batches: 3
  log_every_n_steps: 1
  enable_progress_bar: false

metrics:
  border: 2
