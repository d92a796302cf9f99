# @package _global_
# Paper, Table 5: the STPN of model/backbone=stpn_c3d (its file says what it changes).
defaults:
  - override /model/backbone: stpn_c3d
row: Mid fusion (C3D)
