# Base terms + background temporal consistency L_bt (gamma = 0.1, SPEC section 4).
defaults:
  - base
  - _self_

terms:
  bg_temporal:
    _target_: motionnet_pl.losses.consistency.BackgroundTemporalLoss
    weight: 0.1
    grid: ${data.grid}
    mode: bilinear     # or nearest
    warp: rigid        # or release: the authors' warp, value for value (README)
