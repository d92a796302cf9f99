# How fast the module trains and tests (all off: plain eager fp32 PyTorch). The one place for
# the numeric precision: trainer.precision reads speed.precision.
precision: 32-true     # Lightning's precision: 32-true, bf16-mixed (autocast), 16-mixed, ...
channels_last: false   # conv weights and the BEV input in channels-last memory order
compile: false         # torch.compile the network: true, or a mapping of torch.compile kwargs
fused_optimizer: false # the optimizer's fused implementation (Adam, AdamW: fused=True)
# motionnet-train: glibc keeps freed memory for reuse (utils.malloc.keep_freed_memory), so a
# step does not page-fault its buffers in again; process-wide, for the training process only.
keep_freed_memory: false
# Test with the deployment path (motionnet_pl.deploy.fast.compile_for_inference) instead of the
# training forward, e.g. speed.inference={precision: bf16}: null = the training forward.
inference: null
