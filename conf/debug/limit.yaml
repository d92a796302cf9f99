# @package _global_
# Two short epochs of a few batches each, with checkpoints: `debug=limit`.
defaults:
  - default

trainer:
  max_epochs: 2
  limit_train_batches: 3
  limit_val_batches: 2
  limit_test_batches: 2
