# motionnet-train: fit on the train split, pick the best checkpoint on val, test, print the table.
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
  - callbacks: default
  - paths: default
  - hydra: default
  - experiment: null
  # After the experiment, so they win over it (as in the Lightning-Hydra template).
  - hparams_search: null   # optuna: an Optuna search (a multirun)
  - debug: null            # fdr | limit | overfit | profiler | smoke

task_name: train
method_name: MotionNet
seed: 42
train: true
test: true
ckpt_path: null          # resume: a Lightning checkpoint path, or "last" (its run, its config)
init_from: null          # a NEW run from a checkpoint's weights (fresh optimizer and epoch)
test_checkpoint: best    # weights tested after training: best (on val/loss) or last (epoch)
baseline_static: true    # add the Static Model row (zero motion) to the table
optimized_metric: null   # a key of the results (e.g. test/err_fast_mean) returned to sweepers
tags: []                 # MLflow tags of the run (each `name` or `name:value`), e.g. tags=[baseline,lr:high]
print_config: true       # print the composed config as a tree at start
log_mlflow_model: true   # log the network as an MLflow model (needs an MLflow logger)
registered_model_name: null  # also register that model under this name in the MLflow model registry
