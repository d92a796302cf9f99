# @package _global_
defaults: [table1/spatial]   # the old name of row=table1/spatial
