# @package _global_
# Table 4 row "(0.5, 0.5, 0.5) Delta": BEV occupancy on voxels (0.25, 0.25, 0.4) x (0.5, 0.5, 0.5),
# mapped onto the unchanged 256 x 256 target grid (space-to-depth for the finer x/y).
defaults:
  - override /model/backbone: bev_scaled_stpn
data:
  input_voxel_scale: [0.5, 0.5, 0.5]
