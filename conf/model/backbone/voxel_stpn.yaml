# STPN on VoxelNet-style voxel features (paper, Table 4); needs data.representation=voxel.
# Per voxel C = encoder.channels features; the STPN reads Z x C channels.
defaults:
  - bev_scaled_stpn
  - _self_
encoder:
  _target_: motionnet_pl.models.backbones.encoders.VoxelEncoder
  grid: ${data.grid}
  input_voxel_scale: ${data.input_voxel_scale}
  hidden_channels: 16
  channels: 4
