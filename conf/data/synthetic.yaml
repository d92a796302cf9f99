# The built-in synthetic world, written in nuScenes format on first use, then preprocessed.
# (v3: signals, car following and turns of 2026-12; worlds of older generators stay apart.)
_target_: motionnet_pl.data.datamodule.MotionNetDataModule
root: ${paths.data_dir}/synthetic/world_v3_s${data.synthetic.seed}_n${data.synthetic.num_scenes}
cache_dir: ${data.root}_cache/f${data.num_frames}_g${data.grid.x_range[1]}
synthetic:
  num_scenes: 12
  seed: 0
  duration_s: 20.0
  splits: [0.7, 0.15, 0.15]  # shares of the scenes in train, val, test
  # What the world looks like (motionnet_pl.data.synth.config.WorldConfig). A world is written
  # once per data.root: change data.root too when changing these.
  world:
    annotation_jitter: true   # hand-label noise of the boxes (false: the true boxes)
    class_mix: {}             # category -> frequency multiplier, e.g. {vehicle.bicycle: 3.0}
    max_slope: 0.04           # steepest slope of each ground wave
grid:
  _target_: motionnet_pl.data.grid.Grid
  x_range: [-32.0, 32.0]
  y_range: [-32.0, 32.0]
  z_range: [-3.0, 2.0]
  voxel_size: [0.25, 0.25, 0.4]
num_frames: 5            # input frames T (paper Table 2: 2..7)
frame_spacing: 4         # sweeps between input frames
future_steps: 20         # predicted future sweeps (the heads read it)
ego_compensation: true   # false = sync none (older flag)
# Sweep synchronisation (paper Table 3): gt (recorded ego poses), none, icp (small_gicp).
sync: gt
# Input (paper Table 4): bev occupancy, or voxel / pillar points for the point encoders (use
# model/backbone=voxel_stpn / pillar_stpn); input voxel = grid.voxel_size x input_voxel_scale
# (model/backbone=bev_scaled_stpn maps it onto the unchanged target grid).
representation: bev
input_voxel_scale: [1.0, 1.0, 1.0]
max_points: 0            # points kept per frame for voxel / pillar (0 = all)
cache_variant: auto      # non-default sync / input settings: cache_dir + _<variant>
# Scene split (README "Paper rows"): auto = the root's splits.json (the synthetic world writes
# one), else release, the authors' split of v1.0-trainval; devkit = the earlier split by name.
split: auto
workers: 2
batch_size: 8
eval_batch_size: 1
num_workers: 0
pin_memory: false
persistent_workers: false
pairs: false
# Single-clip training: all = both clips of every train pair (the release's single-clip runs),
# keyframes = one clip per keyframe (half the clips and steps per epoch).
train_clips: all
limit_clips: null
on_bad_clip: raise      # a clip file failing validation at load time: raise | skip (counted)
strict_categories: true # false: category names outside the official list count as "others"
