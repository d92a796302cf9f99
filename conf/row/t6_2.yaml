# @package _global_
defaults: [table6/direct]   # the old name of row=table6/direct
