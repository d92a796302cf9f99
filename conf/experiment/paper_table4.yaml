# @package _global_
# Paper, Table 4: input representations (voxel, pillar, BEV) and BEV at finer / coarser voxels,
# one Hydra multirun:
#   motionnet-train experiment=paper_table4 [data=nuscenes data.root=...]
# Each row is a file of the `row/table4` group (data.representation, data.input_voxel_scale,
# the matching model/backbone and a cache folder of its own). The target grid, and so the
# targets and metrics, stay those of data.grid. Every row is one MLflow run in experiment
# `motionnet-paper-table4`, tagged table=4, row=<row file name>.
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      +row/table4: voxel,pillar,bev,scale_1p0_1p0_0p5,scale_1p0_1p0_1p5,scale_0p5_0p5_0p5,scale_0p5_0p5_1p0,scale_0p5_0p5_1p5

method_name: MotionNet (${hydra:runtime.choices.row/table4})

logger:
  experiment_name: motionnet-paper-table4
  tags:
    table: "4"
    row: ${hydra:runtime.choices.row/table4}

# The release's protocol (README "Paper rows"): its scheduler timing, the last epoch's model.
optim:
  scheduler:
    timing: release
test_checkpoint: last
