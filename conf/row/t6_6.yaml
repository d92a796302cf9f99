# @package _global_
defaults: [table6/js_both]   # the old name of row=table6/js_both
