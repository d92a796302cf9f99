# @package _global_
# Table 4 row "Voxel": VoxelNet-style voxel features from the cached points.
defaults:
  - override /model/backbone: voxel_stpn
data:
  representation: voxel
