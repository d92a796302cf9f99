# @package _global_
# Table 1 of the paper, row "MotionNet + L_ft".
# Trains on pairs as one batch of 2B clips with the release's pair schedule (SPEC section 4).
defaults:
  - override /loss: fg_temporal
  - override /optim: adam_pairs

data:
  pairs: true

table: "1"  # the MLflow tags `table` and `row` (utils/tracking.job_tags)
row: "MotionNet + L_ft"
method_name: "MotionNet + L_ft"
logger:
  run_name: "table1/t1_fg_temporal"
  tags:
    table: "1"
    row: "MotionNet + L_ft"
