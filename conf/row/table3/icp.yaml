# @package _global_
# Table 3 row "ICP": consecutive input frames registered by GICP (small_gicp), estimates chained.
data:
  sync: icp
