# The fast training path, `speed=fast`: bf16 mixed precision, channels-last memory and
# torch.compile of the network (the first steps compile). Its speed-up: BENCHMARKS.md.
defaults:
  - default
  - _self_
precision: bf16-mixed
channels_last: true
compile: true
