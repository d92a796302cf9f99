# The Static Model baseline: zero motion everywhere.
_target_: motionnet_pl.models.static.StaticModel
