# @package _global_
# Table 4 row "Pillar": PointPillars-style pillar features from the cached points.
defaults:
  - override /model/backbone: pillar_stpn
data:
  representation: pillar
