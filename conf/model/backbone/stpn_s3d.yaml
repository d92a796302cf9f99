# STPN, mid fusion, with S3D blocks in the two temporal slots (paper, Table 5):
# separable 3D convs (1x3x3 spatial, then kx1x1 temporal).
defaults:
  - stpn
  - _self_
block:
  _target_: motionnet_pl.models.backbones.temporal.S3DBlock
  _partial_: true
