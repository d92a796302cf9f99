# The LSTM encoder-decoder baseline (paper, Table 1) with MotionNet's heads: `model=lstm`.
defaults:
  - backbone: lstm
  - heads: motionnet
  - _self_
_target_: motionnet_pl.models.motionnet.MotionNet
