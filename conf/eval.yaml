# motionnet-eval: evaluate a checkpoint (ours, or the authors' release), or an MLflow run's logged
# model (run_id=...), on the test split, as a new MLflow run tagged with the source run's id.
defaults:
  - _self_
  - data: synthetic
  - model: motionnet
  - loss: base
  - optim: adam
  - speed: default         # before trainer: trainer.precision reads speed.precision
  - trainer: default
  - postprocess: default
  - metrics: default
  - logger: mlflow
  - paths: default
  - hydra: default
  - experiment: null
  - debug: null            # after the experiment: fdr | limit | overfit | profiler | smoke

task_name: eval
method_name: MotionNet
seed: 42
ckpt_path: null           # a checkpoint file (ours or the authors'), or
run_id: null              # an MLflow run of the tracking store: its logged model or checkpoint
checkpoint_format: auto   # auto | lightning | official (the authors' model_state_dict format)
baseline_static: true
tags: []                  # MLflow tags of the run (each `name` or `name:value`)
print_config: true        # print the composed config as a tree at start
