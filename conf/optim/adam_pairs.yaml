# Train pairs, base + consistency terms (SPEC section 4): Adam 0.0016, same milestones.
defaults:
  - adam
  - _self_

optimizer:
  lr: 0.0016
