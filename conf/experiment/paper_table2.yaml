# @package _global_
# Paper, Table 2: the number of input frames T = 2..7 (0.2 s apart), as one Hydra multirun:
#   motionnet-train experiment=paper_table2 [data=nuscenes data.root=...]
# Data and model follow the one setting `data.num_frames`: the cache is built per frame count
# and the STPN temporal kernels adapt so that T reaches 1 (models/stpn.py, `fusion_kernels`).
# Every row is one MLflow run in experiment `motionnet-paper-table2`, tagged table=2,
# row=frames_<T>.
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      data.num_frames: 2,3,4,5,6,7

# `table` and `row` are read by the tracking code (utils/tracking.job_tags); the logger tags
# repeat them for a logger built without it.
table: "2"
row: frames_${data.num_frames}
method_name: MotionNet (${data.num_frames} frames)

logger:
  experiment_name: motionnet-paper-table2
  tags:
    table: ${table}
    row: ${row}

# The release's protocol (README "Paper rows"): its scheduler timing, the last epoch's model.
optim:
  scheduler:
    timing: release
test_checkpoint: last
