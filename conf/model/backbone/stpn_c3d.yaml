# STPN, mid fusion, with C3D blocks in the two temporal slots (paper, Table 5): full 3D convs 3x3x3.
defaults:
  - stpn
  - _self_
block:
  _target_: motionnet_pl.models.backbones.temporal.C3DBlock
  _partial_: true
