# Data-parallel training on GPUs (Lightning DDP): one process per GPU, gradients all-reduced.
# Each process sees 1/devices of every epoch (Lightning wraps the train/val/test loaders in a
# DistributedSampler); data.batch_size is per process, so the global batch is
# data.batch_size x devices x num_nodes (the official batch 8 on 8 GPUs: data.batch_size=1).
# On SLURM, Lightning reads the ranks from the job (one task per GPU: see hydra/launcher=slurm).
defaults:
  - default
  - _self_
accelerator: gpu
devices: 8
num_nodes: 1
strategy:
  _target_: lightning.pytorch.strategies.DDPStrategy
  process_group_backend: nccl
  find_unused_parameters: false
  # Gradients live in the all-reduce buckets: one copy of them fewer per step.
  gradient_as_bucket_view: true
# BatchNorm statistics over the global batch: worth it when the per-GPU batch is 1 or 2.
sync_batchnorm: false
use_distributed_sampler: true
