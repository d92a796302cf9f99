# STPN, mid fusion, with TSM blocks in the two temporal slots (paper, Table 5):
# temporal shift module (1/8 of the channels each way) + 2D convs.
defaults:
  - stpn
  - _self_
block:
  _target_: motionnet_pl.models.backbones.temporal.TSMBlock
  _partial_: true
