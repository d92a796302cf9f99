# @package _global_
# Paper, Table 1: the Static Model baseline, zero motion everywhere (nothing to train).
defaults:
  - override /model: static
row: Static Model
train: false
baseline_static: false   # this row is the Static Model itself
