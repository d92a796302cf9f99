# Real nuScenes: point data.root at the dataset root (the folder holding v1.0-trainval/), or
# set NUSCENES_ROOT. Preprocessed once into cache_dir, per frame count and crop.
_target_: motionnet_pl.data.datamodule.MotionNetDataModule
root: ${oc.env:NUSCENES_ROOT,/data/nuscenes}
cache_dir: ${paths.data_dir}/nuscenes_cache/f${data.num_frames}_g${data.grid.x_range[1]}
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
split: release           # the authors' scene split (README "Paper rows"; devkit: the earlier one)
workers: 8               # processes preprocessing the scenes into the cache
batch_size: 8
eval_batch_size: 1
num_workers: 4
pin_memory: true
persistent_workers: true
pairs: false
# Single-clip training: all = both clips of every train pair (the release's single-clip runs),
# keyframes = one clip per keyframe (half the clips and steps per epoch).
train_clips: all
limit_clips: null
on_bad_clip: raise      # a clip file failing validation at load time: raise | skip (counted)
strict_categories: true # false: category names outside the official list count as "others"
