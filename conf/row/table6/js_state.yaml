# @package _global_
# Paper, Table 6: jitter suppression by motion state alone.
row: "6.5 state head; relative; J.S. state"
postprocess:
  use_class: false
  use_state: true
