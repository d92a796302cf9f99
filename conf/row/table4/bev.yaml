# @package _global_
# Paper, Table 4: binary occupancy on the default voxel (the default model and data).
row: BEV
data:
  representation: bev
