# SLURM sweeps through submitit: `motionnet-train -m hydra/launcher=slurm
#   hydra.launcher.partition=gpu logger.tracking_uri=http://mlflow-host:5000 seed=1,2,3`.
# One SLURM job per sweep point (a job array), each one a whole training run. For multi-GPU
# jobs keep tasks_per_node = gpus_per_node = trainer.devices: each SLURM task is one DDP rank
# and Lightning reads the ranks from the SLURM environment (trainer=ddp).
# Tracking: every job logs to the sweep's logger.tracking_uri (passed with the job's config);
# use an MLflow server (`mlflow server --backend-store-uri ... --artifacts-destination ...`)
# reachable from the compute nodes, not the default SQLite file (no concurrent writers on NFS).
defaults:
  - submitit_slurm
  - _self_
partition: ${oc.env:SLURM_PARTITION,gpu}
account: null
qos: null
timeout_min: 2880            # 48 h: well above the README estimate for 45 official epochs on 8 GPUs
nodes: 1
gpus_per_node: 8
tasks_per_node: 8
cpus_per_task: 6             # DataLoader workers of each rank (data.num_workers) + 2
mem_gb: 256
array_parallelism: 16        # sweep points running at once
max_num_timeout: 3           # requeue a preempted or timed-out job, resume from last.ckpt
signal_delay_s: 120
setup:
  # The sweep's tracking URI, also for tools run inside the job (mlflow CLI, notebooks).
  - export MLFLOW_TRACKING_URI=${oc.select:logger.tracking_uri,""}
  - export OMP_NUM_THREADS=1
