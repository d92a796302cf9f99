# @package _global_
# Paper, Table 3: sweep synchronisation (no synch., ICP, ground-truth poses;
# conf/row/table3/). Rows other than gt get their own cache folder.
#   motionnet-train -m experiment=paper_table3 [data=nuscenes data.root=...]  # every row
#   motionnet-train experiment=paper_table3 row=table3/icp  # one row
# Every row is one job and one MLflow run in experiment motionnet-paper-table3, tagged
# table=3 and row=<its label> (conf/paper/table.yaml).
defaults:
  - /paper: table
  - /row: table3/gt
  - _self_

table: "3"

hydra:
  sweeper:
    params:
      row: table3/none,table3/icp,table3/gt
