# @package _global_
# Table 1 of the paper, row "MotionNet": single clips (every clip of every pair), optim=adam.
table: "1"  # the MLflow tags `table` and `row` (utils/tracking.job_tags)
row: "MotionNet"
method_name: "MotionNet"
logger:
  run_name: "table1/t1_motionnet"
  tags:
    table: "1"
    row: "MotionNet"
