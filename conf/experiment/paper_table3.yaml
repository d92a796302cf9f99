# @package _global_
# Paper, Table 3: sweep synchronisation (no synch., ICP, ground-truth poses), one Hydra multirun:
#   motionnet-train experiment=paper_table3 [data=nuscenes data.root=...]
# Each row is a file of the `row/table3` group (its overrides; rows other than gt get their own
# cache folder). Every row is one MLflow run in experiment `motionnet-paper-table3`, tagged
# table=3, row=<row file name>.
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      +row/table3: none,icp,gt

method_name: MotionNet (sync ${data.sync})

logger:
  experiment_name: motionnet-paper-table3
  tags:
    table: "3"
    row: ${hydra:runtime.choices.row/table3}

# The release's protocol (README "Paper rows"): its scheduler timing, the last epoch's model.
optim:
  scheduler:
    timing: release
test_checkpoint: last
