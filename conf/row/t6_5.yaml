# @package _global_
# Table 6 of the paper, row "6.5 state head; relative; J.S. state".
postprocess:
  use_class: false
  use_state: true

table: "6"  # the MLflow tags `table` and `row` (utils/tracking.job_tags)
row: "6.5 state head; relative; J.S. state"
method_name: "6.5 state head; relative; J.S. state"
logger:
  run_name: "table6/t6_5"
  tags:
    table: "6"
    row: "6.5 state head; relative; J.S. state"
