# @package _global_
# Paper, Table 6: jitter suppression by class alone.
row: "6.4 state head; relative; J.S. cls"
postprocess:
  use_class: true
  use_state: false
