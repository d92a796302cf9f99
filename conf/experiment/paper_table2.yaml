# @package _global_
# Paper, Table 2: the number of input frames T = 2..7 (conf/row/table2/). Data and model
# follow the one setting `data.num_frames`: the cache is built per frame count and the STPN
# temporal kernels adapt so that T reaches 1 (models/backbones/stpn.py, `fusion_kernels`).
#   motionnet-train -m experiment=paper_table2 [data=nuscenes data.root=...]  # every row
#   motionnet-train experiment=paper_table2 row=table2/frames_3  # one row
# Every row is one job and one MLflow run in experiment motionnet-paper-table2, tagged
# table=2 and row=<its label> (conf/paper/table.yaml).
defaults:
  - /paper: table
  - /row: table2/frames_5
  - _self_

table: "2"

hydra:
  sweeper:
    params:
      row: table2/frames_2,table2/frames_3,table2/frames_4,table2/frames_5,table2/frames_6,table2/frames_7
