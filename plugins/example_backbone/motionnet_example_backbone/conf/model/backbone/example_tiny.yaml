# An external backbone, found through this package's SearchPathPlugin:
#   motionnet-train model/backbone=example_tiny
_target_: motionnet_example_backbone.TinyBEVNet
in_channels: ${grid_cells:${data.grid.z_range},${data.grid.voxel_size[2]}}
num_frames: ${data.num_frames}
width: 16
out_channels: 32   # = model.heads.in_channels (MotionNet's heads take 32)
