# @package _global_
# Paper, Table 1: MotionNet with the L_ft consistency term, trained on pairs as one batch of 2B
# clips with the release's pair schedule (SPEC section 4).
defaults:
  - override /loss: fg_temporal
  - override /optim: adam_pairs
row: "MotionNet + L_ft"
data:
  pairs: true
