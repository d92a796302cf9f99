_target_: motionnet_pl.models.heads.MotionNetHeads
in_channels: 32
num_classes: 5
num_states: 2
future_steps: ${data.future_steps}
