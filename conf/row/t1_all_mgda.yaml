# @package _global_
# Table 1 of the paper, row "MotionNet + {L} + MGDA".
defaults:
  - override /loss: all
  - override /optim: mgda_pairs

data:
  pairs: true          # pairs as one batch of 2B clips, MGDA schedule of pairs

trainer:
  max_epochs: 70

table: "1"  # the MLflow tags `table` and `row` (utils/tracking.job_tags)
row: "MotionNet + {L} + MGDA"
method_name: "MotionNet + {L} + MGDA"
logger:
  run_name: "table1/t1_all_mgda"
  tags:
    table: "1"
    row: "MotionNet + {L} + MGDA"
