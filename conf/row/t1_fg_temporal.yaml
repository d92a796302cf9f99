# @package _global_
defaults: [table1/fg_temporal]   # the old name of row=table1/fg_temporal
