# @package _global_
# Paper, Table 4: BEV occupancy on voxels data.grid.voxel_size x (0.5, 0.5, 1.5), mapped onto
# the unchanged target grid (space-to-depth for a finer x/y).
defaults:
  - override /model/backbone: bev_scaled_stpn
row: "(0.5, 0.5, 1.5) Delta"
data:
  input_voxel_scale: [0.5, 0.5, 1.5]
