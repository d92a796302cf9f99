# @package _global_
# Table 6 of the paper, row "6.2 state head; direct regression; J.S. cls + state".
model:
  heads:
    relative: false      # the head regresses the displacement at each step directly

table: "6"  # the MLflow tags `table` and `row` (utils/tracking.job_tags)
row: "6.2 state head; direct regression; J.S. cls + state"
method_name: "6.2 state head; direct regression; J.S. cls + state"
logger:
  run_name: "table6/t6_2"
  tags:
    table: "6"
    row: "6.2 state head; direct regression; J.S. cls + state"
