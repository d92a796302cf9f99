# @package _global_
# Paper, Table 3: consecutive input frames registered by GICP (small_gicp), estimates chained.
row: ICP
data:
  sync: icp
