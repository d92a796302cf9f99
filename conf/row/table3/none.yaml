# @package _global_
# Table 3 row "No Synch.": every sweep stays in its own sensor frame.
data:
  sync: none
