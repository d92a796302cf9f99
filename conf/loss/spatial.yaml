# Base terms + spatial consistency L_s (alpha = 15, SPEC section 4): `loss=spatial`.
defaults:
  - base
  - _self_

terms:
  spatial:
    _target_: motionnet_pl.losses.consistency.SpatialConsistencyLoss
    weight: 15.0
    pairs: true        # both clips of a train pair, instances present in both (the authors')
