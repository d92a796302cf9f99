# STPN on BEV occupancy at another input resolution (paper, Table 4): the input grid has voxels
# data.grid.voxel_size x data.input_voxel_scale; a finer x/y grid is folded into channels
# (space-to-depth), a coarser one upsampled, so the output stays on the target grid.
defaults:
  - stpn@backbone
  - _self_
_target_: motionnet_pl.models.backbones.encoders.InputAdapter
backbone:
  _partial_: true
grid: ${data.grid}
input_voxel_scale: ${data.input_voxel_scale}
encoder: null
