# @package _global_
# Paper, Table 4: BEV occupancy on voxels data.grid.voxel_size x (1.0, 1.0, 1.5), mapped onto
# the unchanged target grid (space-to-depth for a finer x/y).
defaults:
  - override /model/backbone: bev_scaled_stpn
row: "(1.0, 1.0, 1.5) Delta"
data:
  input_voxel_scale: [1.0, 1.0, 1.5]
