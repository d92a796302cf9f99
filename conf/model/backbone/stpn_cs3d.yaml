# STPN, mid fusion, with CS3D blocks in the two temporal slots (paper, Table 5):
# channel-separated 3D convs (pointwise 1x1x1, then depthwise 3x3x3).
defaults:
  - stpn
  - _self_
block:
  _target_: motionnet_pl.models.backbones.temporal.CS3DBlock
  _partial_: true
