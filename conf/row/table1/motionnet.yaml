# @package _global_
# Paper, Table 1: MotionNet on single clips (every clip of every pair), optim=adam.
row: MotionNet
