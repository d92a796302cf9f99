# @package _global_
defaults: [table1/bg_temporal]   # the old name of row=table1/bg_temporal
