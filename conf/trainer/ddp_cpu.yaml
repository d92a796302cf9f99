# DDP on the CPU with the gloo backend: two processes on one machine, for tests and laptops.
defaults:
  - default
  - _self_
accelerator: cpu
devices: 2
num_nodes: 1
strategy:
  _target_: lightning.pytorch.strategies.DDPStrategy
  process_group_backend: gloo
  find_unused_parameters: false
sync_batchnorm: false
use_distributed_sampler: true
