# STPN on PointPillars-style pillar features (paper, Table 4); needs data.representation=pillar.
defaults:
  - bev_scaled_stpn
  - _self_
encoder:
  _target_: motionnet_pl.models.backbones.encoders.PillarEncoder
  grid: ${data.grid}
  input_voxel_scale: ${data.input_voxel_scale}
  channels: 32
