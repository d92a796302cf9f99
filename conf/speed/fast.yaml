# @package _global_
# The fast training path: bf16 mixed precision (Lightning's precision setting), channels-last
# memory and torch.compile of the network. `speed=fast`. On this repo's 2-core CPU it trains
# 3.0-3.5x faster than eager fp32 with all loss terms (BENCHMARKS.md); the first steps compile
# (about a minute on a CPU). GPU users get the same three switches.
speed:
  channels_last: true
  compile: true
  inference: null   # e.g. {precision: bf16}: test with the deployment path (see speed/default)
trainer:
  precision: bf16-mixed
