# MGDA-UB on train pairs (SPEC section 4): as optim=mgda, x0.5 at epochs 20, 40, 50, 60.
defaults:
  - mgda
  - _self_

scheduler:
  milestones: [20, 40, 50, 60]
