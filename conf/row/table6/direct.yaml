# @package _global_
# Paper, Table 6: the head regresses the displacement at each step directly (not relative
# offsets between steps).
row: "6.2 state head; direct regression; J.S. cls + state"
model:
  heads:
    relative: false
