# Base terms + foreground temporal consistency L_ft (beta = 2.5, SPEC section 4).
defaults:
  - base
  - _self_

terms:
  fg_temporal:
    _target_: motionnet_pl.losses.consistency.ForegroundTemporalLoss
    weight: 2.5
