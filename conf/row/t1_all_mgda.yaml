# @package _global_
defaults: [table1/all_mgda]   # the old name of row=table1/all_mgda
