"""Memory layout: channels-last convolution weights and BEV input (CPU oneDNN's and GPU tensor
cores' native order), shared by the fast inference path and the training module."""

from __future__ import annotations

import torch
from torch import nn


def to_channels_last(model: nn.Module) -> nn.Module:
    """Convert 2D conv weights to ``channels_last`` and 3D conv weights to ``channels_last_3d``
    in place (the rest of the model is 1-D parameters); returns ``model``.

    ``model.to(memory_format=...)`` refuses a model holding both 4-D and 5-D weights, hence the
    per-module conversion.
    """
    for module in model.modules():
        if isinstance(module, nn.Conv2d):
            module.weight.data = module.weight.data.contiguous(memory_format=torch.channels_last)
        elif isinstance(module, nn.Conv3d):
            module.weight.data = module.weight.data.contiguous(memory_format=torch.channels_last_3d)
    return model


def bev_channels_last(bev: torch.Tensor) -> torch.Tensor:
    """``bev [B, T, Z, H, W]`` with memory order ``B, T, H, W, Z``: every frame (``Z`` the conv
    channels) is then channels-last after ``flatten(0, 1)`` without a copy."""
    return bev.permute(0, 1, 3, 4, 2).contiguous().permute(0, 1, 4, 2, 3)


__all__ = ["bev_channels_last", "to_channels_last"]
