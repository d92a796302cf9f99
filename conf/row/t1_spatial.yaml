# @package _global_
# Table 1 of the paper, row "MotionNet + L_s".
defaults:
  - override /loss: spatial

table: "1"  # the MLflow tags `table` and `row` (utils/tracking.job_tags)
row: "MotionNet + L_s"
method_name: "MotionNet + L_s"
logger:
  run_name: "table1/t1_spatial"
  tags:
    table: "1"
    row: "MotionNet + L_s"
