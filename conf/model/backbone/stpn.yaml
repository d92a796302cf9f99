_target_: motionnet_pl.models.backbones.stpn.STPN
in_channels: ${grid_cells:${data.grid.z_range},${data.grid.voxel_size[2]}}
num_frames: ${data.num_frames}
