# Real nuScenes: point data.root at the dataset root (the folder holding v1.0-trainval/).
defaults:
  - synthetic
  - _self_
root: ${oc.env:NUSCENES_ROOT,/data/nuscenes}
cache_dir: ${paths.data_dir}/nuscenes_cache/f${data.num_frames}_g${data.grid.x_range[1]}
synthetic: null
split: release           # the authors' scene split (data.split=devkit: the earlier one)
workers: 8
num_workers: 4
pin_memory: true
persistent_workers: true
