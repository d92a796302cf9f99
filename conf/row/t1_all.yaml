# @package _global_
defaults: [table1/all]   # the old name of row=table1/all
