# @package _global_
# Paper, Table 4: PointPillars-style pillar features from the cached points.
defaults:
  - override /model/backbone: pillar_stpn
row: Pillar
data:
  representation: pillar
