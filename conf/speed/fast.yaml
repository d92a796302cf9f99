# The fast training path, `speed=fast`: mixed precision where the device has native bf16,
# channels-last memory, torch.compile of the network (the first steps compile), the fused
# optimizer and glibc keeping freed memory. Its speed-up: BENCHMARKS.md.
defaults:
  - default
  - _self_
# auto: bf16-mixed on CPUs with AVX512-BF16 / AMX and on GPUs with bf16, else 32-true (an
# AVX2-only CPU emulates bf16, 10x or more slower); the resolved value is what the run records.
precision: auto
channels_last: true
compile: true
fused_optimizer: true
keep_freed_memory: true
