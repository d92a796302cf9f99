# @package _global_
# Paper, Table 1: the three consistency terms and MGDA-UB, on pairs as one batch of 2B clips
# with the MGDA schedule of pairs (SPEC section 4).
defaults:
  - override /loss: all
  - override /optim: mgda_pairs
row: "MotionNet + {L} + MGDA"
data:
  pairs: true
trainer:
  max_epochs: 70
