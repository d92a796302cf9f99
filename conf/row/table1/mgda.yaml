# @package _global_
# Paper, Table 1: MotionNet with MGDA-UB on single clips, the official MGDA schedule
# (SPEC section 4).
defaults:
  - override /optim: mgda
row: "MotionNet + MGDA"
trainer:
  max_epochs: 70
