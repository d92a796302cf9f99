# @package _global_
# Paper, Table 4: VoxelNet-style voxel features from the cached points.
defaults:
  - override /model/backbone: voxel_stpn
row: Voxel
data:
  representation: voxel
