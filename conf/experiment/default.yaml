# @package _global_
# The embedded default (`make train`): a small synthetic world, trained and tested on a
# 2-core CPU (time: BENCHMARKS.md). Same network as the paper; a smaller grid and a short schedule.
defaults:
  - override /trainer: cpu

data:
  synthetic:
    num_scenes: 8
    duration_s: 20.0
    workers: 2
    # Two test scenes (5 / 1 / 2): the test table rests on twice the cells of one.
    splits: [0.625, 0.125, 0.25]
    # Rare classes raised so that every class's test accuracy rests on a few hundred cells.
    world:
      class_mix: {vehicle.bicycle: 6.5, human.pedestrian.adult: 4.0}
  grid:
    x_range: [-16.0, 16.0]
    y_range: [-16.0, 16.0]
  batch_size: 4
  workers: 2

# Single clips train on both clips of every pair (data.train_clips=all, as the release), so
# 3 epochs are as many steps as 6 epochs of one clip per keyframe.
trainer:
  max_epochs: 3

optim:
  optimizer:
    lr: 0.002
  scheduler:
    milestones: [2]

metrics:
  border: 4

logger:
  experiment_name: motionnet-default
