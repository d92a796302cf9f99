# @package _global_
# Paper, Table 1: MotionNet with the L_bt consistency term, trained on pairs as one batch of 2B
# clips with the release's pair schedule (SPEC section 4).
defaults:
  - override /loss: bg_temporal
  - override /optim: adam_pairs
row: "MotionNet + L_bt"
data:
  pairs: true
