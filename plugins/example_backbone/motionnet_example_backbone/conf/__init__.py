"""Hydra configs shipped by the example backbone (read as ``pkg://motionnet_example_backbone.conf``)."""
