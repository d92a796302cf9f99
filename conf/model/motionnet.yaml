# MotionNet = STPN backbone + the three heads (SPEC section 3).
defaults:
  - backbone: stpn
  - heads: motionnet
  - _self_
_target_: motionnet_pl.models.motionnet.MotionNet
