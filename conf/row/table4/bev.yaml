# @package _global_
# Table 4 row "BEV": binary occupancy on the default voxel (the default model and data).
data:
  representation: bev
