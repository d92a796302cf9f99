# STPN with early temporal fusion (paper, Table 5; SPEC section 3).
# T1..T4 for 5 frames: 1, 1, 1, 1 (two STC blocks without downsampling fuse the frames first).
defaults:
  - stpn
  - _self_
fusion: early
