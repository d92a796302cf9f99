"""Tests of motionnet_pl.optim."""
