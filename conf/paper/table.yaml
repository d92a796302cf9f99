# @package _global_
# What the six paper tables share (`experiment=paper_table<N>`, which sets `table` and picks a
# default `row`). A row is one file `conf/row/table<N>/<name>.yaml` that writes the paper's row
# label once, as `row`; the names below derive from `table` and `row`, the MLflow tags `table`
# and `row` too (tracking.runs.job_tags; the logger's tags repeat them for a logger built
# without it). `-m` runs the table (hydra.sweeper.params.row), without it one row.
task_name: paper_table${table}
method_name: ${row}
logger:
  experiment_name: motionnet-paper-table${table}
  run_name: ${hydra:runtime.choices.row}   # the row as typed: table1/all_mgda
  tags:
    table: ${table}
    row: ${row}

# The release's protocol (docs/paper_protocol.md): its scheduler timing, the last epoch's model.
optim:
  scheduler:
    timing: release
test_checkpoint: last
