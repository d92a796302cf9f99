# @package _global_
# Lightning's simple profiler over one short epoch; its report is printed at the end and written
# to the run folder (`debug=profiler`, `trainer.profiler=advanced` for cProfile).
defaults:
  - default

trainer:
  max_epochs: 1
  limit_train_batches: 5
  limit_val_batches: 2
  limit_test_batches: 2
  profiler:
    _target_: lightning.pytorch.profilers.SimpleProfiler
    dirpath: ${paths.output_dir}
    filename: profiler
