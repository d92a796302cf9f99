# motionnet-eval: evaluate a checkpoint (ours, or the authors' release) on the test split.
defaults:
  - _self_
  - data: synthetic
  - model: motionnet
  - loss: base
  - optim: adam
  - trainer: default
  - speed: default
  - logger: mlflow
  - paths: default
  - hydra: default
  - experiment: null

task_name: eval
method_name: MotionNet
seed: 42
ckpt_path: ???            # a checkpoint file
checkpoint_format: auto   # auto | lightning | official (the authors' model_state_dict format)
baseline_static: true

postprocess:
  use_class: true
  use_state: true
  min_norm: 0.2

metrics:
  border: 8
