# Single clips, base terms (SPEC section 4): Adam 0.002, x0.5 at epochs 10, 20, 30, 40.
# timing: lightning (decay after epoch m) or release (one epoch earlier, as the authors'
# scripts step their scheduler at the start of each epoch; the paper experiments set it).
optimizer:
  _target_: torch.optim.Adam
  _partial_: true
  lr: 0.002
scheduler:
  _target_: motionnet_pl.optim.schedule.multistep_lr
  _partial_: true
  milestones: [10, 20, 30, 40]
  gamma: 0.5
  timing: lightning
