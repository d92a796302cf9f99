"""Backbones, heads and the assembled MotionNet network."""

from motionnet_pl.models.output import MotionNetOutput

__all__ = ["MotionNetOutput"]
