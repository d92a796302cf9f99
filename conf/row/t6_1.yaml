# @package _global_
# Table 6 of the paper, row "6.1 no state head; relative; J.S. cls".
model:
  heads:
    use_state: false
loss:
  terms:
    state: null          # no state head, no state loss
postprocess:
  use_class: true
  use_state: false

table: "6"  # the MLflow tags `table` and `row` (utils/tracking.job_tags)
row: "6.1 no state head; relative; J.S. cls"
method_name: "6.1 no state head; relative; J.S. cls"
logger:
  run_name: "table6/t6_1"
  tags:
    table: "6"
    row: "6.1 no state head; relative; J.S. cls"
