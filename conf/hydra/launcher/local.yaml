# Local parallel sweeps: `motionnet-train -m hydra/launcher=local seed=1,2,3,4`.
# joblib (loky) runs n_jobs jobs at a time, each in its own process; give each job its share of
# the cores (trainer=cpu jobs use torch's intra-op threads: OMP_NUM_THREADS=cores/n_jobs).
# Every job logs to the tracking store of the sweep (logger.tracking_uri), one MLflow run each.
defaults:
  - joblib
  - _self_
n_jobs: 2
backend: loky
prefer: processes
