# @package _global_
# The old name of `speed=bf16` (the precision is set in the speed group): the default trainer.
defaults:
  - default@trainer
  - override /speed: bf16
