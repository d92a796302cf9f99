# Apple silicon (Metal Performance Shaders): `trainer=mps`.
defaults:
  - default
  - _self_
accelerator: mps
devices: 1
