# @package _global_
# One train, one validation and one test batch (Lightning's fast_dev_run): `debug=fdr`.
defaults:
  - default

trainer:
  fast_dev_run: true
