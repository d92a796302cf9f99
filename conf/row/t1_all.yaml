# @package _global_
# Table 1 of the paper, row "MotionNet + L_s + L_ft + L_bt".
defaults:
  - override /loss: all

table: "1"  # the MLflow tags `table` and `row` (utils/tracking.job_tags)
row: "MotionNet + L_s + L_ft + L_bt"
method_name: "MotionNet + L_s + L_ft + L_bt"
logger:
  run_name: "table1/t1_all"
  tags:
    table: "1"
    row: "MotionNet + L_s + L_ft + L_bt"
