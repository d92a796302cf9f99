# bf16 mixed precision (autocast) on CPU (AVX512-BF16 / AMX) or GPU: `trainer=bf16`.
defaults:
  - default
precision: bf16-mixed
