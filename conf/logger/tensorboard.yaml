# TensorBoard event files under <output_dir>/tensorboard (`pip install tensorboard`, the
# `tensorboard` extra), no MLflow. `tensorboard --logdir runs` to browse them.
tensorboard:
  _target_: lightning.pytorch.loggers.TensorBoardLogger
  save_dir: ${paths.output_dir}
  name: tensorboard
  version: 0
  default_hp_metric: false
