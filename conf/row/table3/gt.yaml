# @package _global_
# Paper, Table 3: past sweeps moved by the recorded ego poses (the default).
row: GT Synch.
data:
  sync: gt
