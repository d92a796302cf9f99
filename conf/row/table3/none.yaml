# @package _global_
# Paper, Table 3: every sweep stays in its own sensor frame.
row: No Synch.
data:
  sync: none
