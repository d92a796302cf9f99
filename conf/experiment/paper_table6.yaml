# @package _global_
# The paper's Table 6 (training and prediction strategies), as one Hydra multirun:
#   motionnet-train -m experiment=paper_table6
# Rows (conf/row/t6_*.yaml): state head on/off, relative offsets vs direct regression, jitter
# suppression with class / state / both / none. Each row is one job and one MLflow run tagged
# `table` and `row`. Rows 3-6 differ only at inference: `motionnet-eval` of row 6's checkpoint
# with `postprocess.use_class=... postprocess.use_state=...` gives them without training.
defaults:
  - /row: t6_6
  - _self_

task_name: paper_table6

# The release's protocol (README "Paper rows"): its scheduler timing, the last epoch's model.
optim:
  scheduler:
    timing: release
test_checkpoint: last

logger:
  experiment_name: motionnet-paper-table6

hydra:
  sweeper:
    params:
      row: t6_1,t6_2,t6_3,t6_4,t6_5,t6_6
