# @package _global_
# Paper, Table 1: MotionNet with the three consistency terms, trained on pairs as one batch of
# 2B clips with the release's pair schedule (SPEC section 4).
defaults:
  - override /loss: all
  - override /optim: adam_pairs
row: "MotionNet + L_s + L_ft + L_bt"
data:
  pairs: true
