# @package _global_
# Table 1 of the paper, row "MotionNet + L_ft".
defaults:
  - override /loss: fg_temporal

table: "1"  # the MLflow tags `table` and `row` (utils/tracking.job_tags)
row: "MotionNet + L_ft"
method_name: "MotionNet + L_ft"
logger:
  run_name: "table1/t1_fg_temporal"
  tags:
    table: "1"
    row: "MotionNet + L_ft"
