# @package _global_
# Table 1 of the paper, row "MotionNet + L_bt".
defaults:
  - override /loss: bg_temporal

table: "1"  # the MLflow tags `table` and `row` (utils/tracking.job_tags)
row: "MotionNet + L_bt"
method_name: "MotionNet + L_bt"
logger:
  run_name: "table1/t1_bg_temporal"
  tags:
    table: "1"
    row: "MotionNet + L_bt"
