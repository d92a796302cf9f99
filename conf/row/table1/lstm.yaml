# @package _global_
# Paper, Table 1: the convolutional LSTM encoder-decoder backbone with MotionNet's heads.
defaults:
  - override /model: lstm
row: LSTM-Encoder-Decoder
