# @package _global_
# Paper, Table 5: the STPN of model/backbone=stpn (its file says what it changes).
defaults:
  - override /model/backbone: stpn
row: Mid fusion (STC)
