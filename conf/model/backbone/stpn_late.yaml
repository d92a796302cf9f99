# STPN with late temporal fusion (paper, Table 5; SPEC section 3).
# T1..T4 for 5 frames: 5, 5, 3, 1 (temporal convs in levels 3 and 4).
defaults:
  - stpn
  - _self_
fusion: late
