# @package _global_
# Table 1 of the paper, row "MotionNet + MGDA".
defaults:
  - override /optim: mgda

trainer:
  max_epochs: 70         # the official MGDA schedule (SPEC section 4)

table: "1"  # the MLflow tags `table` and `row` (utils/tracking.job_tags)
row: "MotionNet + MGDA"
method_name: "MotionNet + MGDA"
logger:
  run_name: "table1/t1_mgda"
  tags:
    table: "1"
    row: "MotionNet + MGDA"
