# The built-in synthetic world, written in nuScenes format on first use, then preprocessed.
_target_: motionnet_pl.data.datamodule.MotionNetDataModule
root: ${paths.data_dir}/synthetic/world_s${data.synthetic.seed}_n${data.synthetic.num_scenes}
cache_dir: ${data.root}_cache/f${data.num_frames}_g${data.grid.x_range[1]}
synthetic:
  num_scenes: 12
  seed: 0
  duration_s: 20.0
grid:
  _target_: motionnet_pl.data.grid.Grid
  x_range: [-32.0, 32.0]
  y_range: [-32.0, 32.0]
  z_range: [-3.0, 2.0]
  voxel_size: [0.25, 0.25, 0.4]
num_frames: 5
frame_spacing: 4
ego_compensation: true
workers: 2
batch_size: 8
eval_batch_size: 1
num_workers: 0
pin_memory: false
persistent_workers: false
pairs: false
limit_clips: null
