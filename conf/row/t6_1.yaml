# @package _global_
defaults: [table6/no_state_head]   # the old name of row=table6/no_state_head
