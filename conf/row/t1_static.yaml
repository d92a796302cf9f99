# @package _global_
defaults: [table1/static]   # the old name of row=table1/static
