# @package _global_
# Paper, Table 2: 7 input frames (the cache and the STPN's temporal kernels follow).
row: MotionNet (${data.num_frames} frames)
data:
  num_frames: 7
