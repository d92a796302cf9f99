# @package _global_
# Table 1 of the paper, row "MotionNet + L_s".
# Trains on pairs as one batch of 2B clips with the release's pair schedule (SPEC section 4).
defaults:
  - override /loss: spatial
  - override /optim: adam_pairs

data:
  pairs: true

table: "1"  # the MLflow tags `table` and `row` (utils/tracking.job_tags)
row: "MotionNet + L_s"
method_name: "MotionNet + L_s"
logger:
  run_name: "table1/t1_spatial"
  tags:
    table: "1"
    row: "MotionNet + L_s"
