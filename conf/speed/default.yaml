# Training and evaluation speed switches of MotionNetModule (all off: plain eager PyTorch).
channels_last: false   # conv weights and the BEV input in channels-last memory order
compile: false         # torch.compile the network: true, or a mapping of torch.compile kwargs
