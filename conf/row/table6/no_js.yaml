# @package _global_
# Paper, Table 6: no jitter suppression. As in the release one switch: nothing is zeroed (no
# 0.2 m rule either).
row: "6.3 state head; relative; no J.S."
postprocess:
  use_class: false
  use_state: false
  min_norm: null
