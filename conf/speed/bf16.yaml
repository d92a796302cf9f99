# bf16 mixed precision (autocast) alone, on CPU (AVX512-BF16 / AMX) or GPU: `speed=bf16`.
defaults:
  - default
  - _self_
precision: bf16-mixed
