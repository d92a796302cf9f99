# @package _global_
# Paper, Table 6: MotionNet as published, jitter suppression by class and motion state.
row: "6.6 state head; relative; J.S. cls + state (MotionNet)"
postprocess:
  use_class: true
  use_state: true
