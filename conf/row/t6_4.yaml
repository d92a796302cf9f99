# @package _global_
# Table 6 of the paper, row "6.4 state head; relative; J.S. cls".
postprocess:
  use_class: true
  use_state: false

table: "6"  # the MLflow tags `table` and `row` (utils/tracking.job_tags)
row: "6.4 state head; relative; J.S. cls"
method_name: "6.4 state head; relative; J.S. cls"
logger:
  run_name: "table6/t6_4"
  tags:
    table: "6"
    row: "6.4 state head; relative; J.S. cls"
