# @package _global_
# The paper's Table 1 (perception and motion prediction): the Static Model, the LSTM
# baseline, MotionNet and its consistency terms and MGDA (conf/row/table1/).
#   motionnet-train -m experiment=paper_table1 [data=nuscenes data.root=...]  # every row
#   motionnet-train experiment=paper_table1 row=table1/all_mgda  # one row
# Every row is one job and one MLflow run in experiment motionnet-paper-table1, tagged
# table=1 and row=<its label> (conf/paper/table.yaml).
# Official settings (SPEC section 4): the default data, 45 epochs (70 under MGDA).
defaults:
  - /paper: table
  - /row: table1/motionnet
  - _self_

table: "1"

hydra:
  sweeper:
    params:
      row: table1/static,table1/lstm,table1/motionnet,table1/spatial,table1/fg_temporal,table1/bg_temporal,table1/all,table1/mgda,table1/all_mgda
