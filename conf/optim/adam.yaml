# Official schedule (SPEC section 4): Adam 0.0016, x0.5 at epochs 10, 20, 30, 40.
optimizer:
  _target_: torch.optim.Adam
  _partial_: true
  lr: 0.0016
scheduler:
  _target_: torch.optim.lr_scheduler.MultiStepLR
  _partial_: true
  milestones: [10, 20, 30, 40]
  gamma: 0.5
