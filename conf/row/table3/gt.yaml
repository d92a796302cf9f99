# @package _global_
# Table 3 row "GT Synch.": past sweeps moved by the recorded ego poses (the default).
data:
  sync: gt
