# @package _global_
# The paper's Table 1 (perception and motion prediction), as one Hydra multirun:
#   motionnet-train -m experiment=paper_table1
# Each row (conf/row/t1_*.yaml) is one job and one MLflow run tagged `table` and `row`.
# One row alone: motionnet-train experiment=paper_table1 row=t1_all_mgda
# Official settings (SPEC section 4): the default data, 45 epochs (70 under MGDA).
defaults:
  - /row: t1_motionnet
  - _self_

task_name: paper_table1

# The release's protocol (README "Paper rows"): its scheduler timing, the last epoch's model.
optim:
  scheduler:
    timing: release
test_checkpoint: last

logger:
  experiment_name: motionnet-paper-table1

hydra:
  sweeper:
    params:
      row: t1_static,t1_lstm,t1_motionnet,t1_spatial,t1_fg_temporal,t1_bg_temporal,t1_all,t1_mgda,t1_all_mgda
