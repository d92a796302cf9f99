# @package _global_
# Paper, Table 5: temporal fusion (early, mid, late with STC blocks) and the block type in the
# mid-fusion slots (C3D, S3D, TSM, CS3D), as one Hydra multirun over `model/backbone`:
#   motionnet-train experiment=paper_table5 [data=nuscenes data.root=...]
# Every row is one MLflow run in experiment `motionnet-paper-table5`, tagged table=5 and
# row=<backbone config name> (stpn = STC, mid fusion).
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      model/backbone: stpn_early,stpn,stpn_late,stpn_c3d,stpn_s3d,stpn_tsm,stpn_cs3d

# `table` and `row` are read by the tracking code (utils/tracking.job_tags); the logger tags
# repeat them for a logger built without it.
table: "5"
row: ${hydra:runtime.choices.model/backbone}
method_name: MotionNet (${hydra:runtime.choices.model/backbone})

logger:
  experiment_name: motionnet-paper-table5
  tags:
    table: ${table}
    row: ${row}

# The release's protocol (README "Paper rows"): its scheduler timing, the last epoch's model.
optim:
  scheduler:
    timing: release
test_checkpoint: last
