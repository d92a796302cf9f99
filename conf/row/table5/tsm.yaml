# @package _global_
# Paper, Table 5: the STPN of model/backbone=stpn_tsm (its file says what it changes).
defaults:
  - override /model/backbone: stpn_tsm
row: Mid fusion (TSM)
