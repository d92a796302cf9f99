# @package _global_
# Overfit one training batch (the loss should fall towards zero): `debug=overfit`.
defaults:
  - default

trainer:
  max_epochs: 20
  overfit_batches: 1
  limit_test_batches: 1
  log_every_n_steps: 1
