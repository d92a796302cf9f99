# @package _global_
# Paper, Table 4: input representations (voxel, pillar, BEV) and BEV at finer / coarser
# voxels (conf/row/table4/: data.representation, data.input_voxel_scale, the matching
# model/backbone and a cache folder of its own). The target grid, and so the targets and
# metrics, stay those of data.grid.
#   motionnet-train -m experiment=paper_table4 [data=nuscenes data.root=...]  # every row
#   motionnet-train experiment=paper_table4 row=table4/pillar  # one row
# Every row is one job and one MLflow run in experiment motionnet-paper-table4, tagged
# table=4 and row=<its label> (conf/paper/table.yaml).
defaults:
  - /paper: table
  - /row: table4/bev
  - _self_

table: "4"

hydra:
  sweeper:
    params:
      row: table4/voxel,table4/pillar,table4/bev,table4/scale_1p0_1p0_0p5,table4/scale_1p0_1p0_1p5,table4/scale_0p5_0p5_0p5,table4/scale_0p5_0p5_1p0,table4/scale_0p5_0p5_1p5
