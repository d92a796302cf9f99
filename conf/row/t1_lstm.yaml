# @package _global_
# Table 1 of the paper, row "LSTM-Encoder-Decoder": its backbone with MotionNet's heads.
defaults:
  - override /model: lstm

table: "1"  # the MLflow tags `table` and `row` (utils/tracking.job_tags)
row: "LSTM-Encoder-Decoder"
method_name: "LSTM-Encoder-Decoder"
logger:
  run_name: "table1/t1_lstm"
  tags:
    table: "1"
    row: "LSTM-Encoder-Decoder"
