# @package _global_
defaults: [table6/no_js]   # the old name of row=table6/no_js
