# @package _global_
# Table 1 of the paper, row "Static Model".
defaults:
  - override /model: static

train: false             # nothing to learn: zero motion everywhere
baseline_static: false   # this row is the Static Model itself
table: "1"  # the MLflow tags `table` and `row` (utils/tracking.job_tags)
row: "Static Model"
method_name: "Static Model"
logger:
  run_name: "table1/t1_static"
  tags:
    table: "1"
    row: "Static Model"
