# @package _global_
# Table 1 of the paper, row "MotionNet + L_s + L_ft + L_bt".
# Trains on pairs as one batch of 2B clips with the release's pair schedule (SPEC section 4).
defaults:
  - override /loss: all
  - override /optim: adam_pairs

data:
  pairs: true

table: "1"  # the MLflow tags `table` and `row` (utils/tracking.job_tags)
row: "MotionNet + L_s + L_ft + L_bt"
method_name: "MotionNet + L_s + L_ft + L_bt"
logger:
  run_name: "table1/t1_all"
  tags:
    table: "1"
    row: "MotionNet + L_s + L_ft + L_bt"
