# @package _global_
# The paper's Table 6 (training and prediction strategies; conf/row/table6/): state head
# on/off, relative offsets vs direct regression, jitter suppression with class / state / both /
# none. Rows no_js ... js_both differ only at inference: `motionnet-eval` of js_both's
# checkpoint with `postprocess.use_class=... postprocess.use_state=...` gives them without
# training.
#   motionnet-train -m experiment=paper_table6 [data=nuscenes data.root=...]  # every row
#   motionnet-train experiment=paper_table6 row=table6/direct  # one row
# Every row is one job and one MLflow run in experiment motionnet-paper-table6, tagged
# table=6 and row=<its label> (conf/paper/table.yaml).
defaults:
  - /paper: table
  - /row: table6/js_both
  - _self_

table: "6"

hydra:
  sweeper:
    params:
      row: table6/no_state_head,table6/direct,table6/no_js,table6/js_class,table6/js_state,table6/js_both
