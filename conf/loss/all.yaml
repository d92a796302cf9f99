# Base terms + L_s + L_ft + L_bt with the official weights (the paper's "+ {L}").
defaults:
  - spatial
  - fg_temporal
  - bg_temporal
  - _self_
