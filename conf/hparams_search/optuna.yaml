# @package _global_
# An Optuna search over the learning rate, the batch size and the base loss weights:
#   motionnet-train hparams_search=optuna                      (a multirun by itself)
#   motionnet-train hparams_search=optuna debug=smoke hydra.sweeper.n_trials=4
# Our sweeper plugin over current Optuna (plugins/hydra_plugins/motionnet_optuna). The search
# is one MLflow parent run, each trial one child run; the best trial is tagged best_trial=true.
# A validation metric: the loss itself changes with the loss weights, so it cannot rank them.
defaults:
  - override /hydra/sweeper: optuna

optimized_metric: val/err_slow_mean

hydra:
  mode: MULTIRUN
  sweeper:
    direction: minimize
    n_trials: 20
    n_jobs: 1
    sampler:
      _target_: optuna.samplers.TPESampler
      seed: 1234
      n_startup_trials: 5
    params:
      optim.optimizer.lr: tag(log, interval(1e-4, 1e-2))
      data.batch_size: choice(2, 4, 8)
      loss.terms.cls.weight: interval(0.5, 2.0)
      loss.terms.state.weight: interval(0.5, 2.0)
      loss.terms.motion.weight: interval(0.5, 2.0)
