# @package _global_
defaults: [table6/js_state]   # the old name of row=table6/js_state
