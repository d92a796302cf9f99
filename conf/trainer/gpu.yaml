# One CUDA GPU: `trainer=gpu` (several GPUs in one process group: trainer=ddp).
defaults:
  - default
  - _self_
accelerator: gpu
devices: 1
