# @package _global_
# Paper, Table 6: no state head (and no state loss); jitter suppression by class alone.
row: "6.1 no state head; relative; J.S. cls"
model:
  heads:
    use_state: false
loss:
  terms:
    state: null
postprocess:
  use_class: true
  use_state: false
