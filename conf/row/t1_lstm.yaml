# @package _global_
defaults: [table1/lstm]   # the old name of row=table1/lstm
