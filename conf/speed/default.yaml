# Training and evaluation speed switches of MotionNetModule (all off: plain eager PyTorch).
channels_last: false   # conv weights and the BEV input in channels-last memory order
compile: false         # torch.compile the network: true, or a mapping of torch.compile kwargs
# Test with the deployment path (motionnet_pl.deploy.fast.compile_for_inference) instead of the
# training forward, e.g. speed.inference={precision: bf16}: null = the training forward.
inference: null
