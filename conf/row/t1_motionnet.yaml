# @package _global_
defaults: [table1/motionnet]   # the old name of row=table1/motionnet
