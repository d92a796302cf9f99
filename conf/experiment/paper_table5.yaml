# @package _global_
# Paper, Table 5: temporal fusion (early, mid, late with STC blocks) and the block type in
# the mid-fusion slots (C3D, S3D, TSM, CS3D), one model/backbone per row (conf/row/table5/).
#   motionnet-train -m experiment=paper_table5 [data=nuscenes data.root=...]  # every row
#   motionnet-train experiment=paper_table5 row=table5/c3d  # one row
# Every row is one job and one MLflow run in experiment motionnet-paper-table5, tagged
# table=5 and row=<its label> (conf/paper/table.yaml).
defaults:
  - /paper: table
  - /row: table5/mid
  - _self_

table: "5"

hydra:
  sweeper:
    params:
      row: table5/early,table5/mid,table5/late,table5/c3d,table5/s3d,table5/tsm,table5/cs3d
