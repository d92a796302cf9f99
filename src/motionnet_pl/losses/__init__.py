"""Loss terms (``LossTerm``: name, weight, ``__call__(outputs, batch)``), built by config."""

from motionnet_pl.losses.base import LossTerm
from motionnet_pl.losses.terms import ClassificationLoss, MotionLoss, StateLoss

__all__ = ["ClassificationLoss", "LossTerm", "MotionLoss", "StateLoss"]
