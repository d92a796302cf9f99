# @package _global_
defaults: [table1/mgda]   # the old name of row=table1/mgda
