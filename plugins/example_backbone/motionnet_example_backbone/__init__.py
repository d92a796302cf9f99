"""An example external backbone for motionnet-pl: ``model/backbone=example_tiny``."""

from motionnet_example_backbone.backbone import TinyBEVNet

__all__ = ["TinyBEVNet"]
