# The fast training path, `speed=fast`: bf16 mixed precision, channels-last memory,
# torch.compile of the network (the first steps compile), the fused optimizer and glibc keeping
# freed memory. Its speed-up: BENCHMARKS.md.
defaults:
  - default
  - _self_
precision: bf16-mixed
channels_last: true
compile: true
fused_optimizer: true
keep_freed_memory: true
