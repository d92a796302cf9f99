# @package _global_
# Table 6 of the paper, row "6.3 state head; relative; no J.S.".
# As in the release, one switch: no J.S. zeroes nothing (no 0.2 m rule either).
postprocess:
  use_class: false
  use_state: false
  min_norm: null

table: "6"  # the MLflow tags `table` and `row` (utils/tracking.job_tags)
row: "6.3 state head; relative; no J.S."
method_name: "6.3 state head; relative; no J.S."
logger:
  run_name: "table6/t6_3"
  tags:
    table: "6"
    row: "6.3 state head; relative; no J.S."
