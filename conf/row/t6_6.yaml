# @package _global_
# Table 6 of the paper, row "6.6 state head; relative; J.S. cls + state (MotionNet)".
postprocess:
  use_class: true
  use_state: true

table: "6"  # the MLflow tags `table` and `row` (utils/tracking.job_tags)
row: "6.6 state head; relative; J.S. cls + state (MotionNet)"
method_name: "6.6 state head; relative; J.S. cls + state (MotionNet)"
logger:
  run_name: "table6/t6_6"
  tags:
    table: "6"
    row: "6.6 state head; relative; J.S. cls + state (MotionNet)"
