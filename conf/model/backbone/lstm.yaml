# Convolutional LSTM encoder-decoder with skip connections (Schreiber et al. 2019; paper, Table 1).
_target_: motionnet_pl.models.backbones.lstm.ConvLSTMEncoderDecoder
in_channels: ${grid_cells:${data.grid.z_range},${data.grid.voxel_size[2]}}
num_frames: ${data.num_frames}
channels: [32, 64, 128, 256]
