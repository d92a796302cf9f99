"""A deliberately small backbone: early fusion by stacking the frames as channels, a two-level
U-Net. It shows the backbone contract of motionnet-pl (ARCHITECTURE.md, Model) and nothing
else: ``forward(bev [B, T, Z, H, W]) -> [B, out_channels, H, W]`` and an ``out_channels``
attribute."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def _conv(in_channels: int, out_channels: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(in_channels, out_channels, 3, stride=stride, padding=1, bias=False),
        nn.BatchNorm2d(out_channels),
        nn.ReLU(inplace=True),
    )


class TinyBEVNet(nn.Module):
    """``bev [B, T, Z, H, W] -> [B, out_channels, H, W]``; H and W must be even.

    Args:
        in_channels: height bins ``Z``.
        num_frames: frames ``T`` (stacked with the height bins: ``T * Z`` input channels).
        width: channels at full resolution (twice that at half resolution).
        out_channels: channels of the output map (MotionNet's heads take 32).
    """

    def __init__(self, in_channels: int, num_frames: int, width: int = 16, out_channels: int = 32):
        super().__init__()
        self.in_channels = in_channels
        self.num_frames = num_frames
        self.out_channels = out_channels
        self.stem = _conv(in_channels * num_frames, width)
        self.down = _conv(width, 2 * width, stride=2)
        self.up = _conv(3 * width, out_channels)

    def forward(self, bev: torch.Tensor) -> torch.Tensor:
        if bev.dim() != 5 or bev.shape[1:3] != (self.num_frames, self.in_channels):
            raise ValueError(
                f"TinyBEVNet expects bev [B, T={self.num_frames}, Z={self.in_channels}, H, W], "
                f"got {list(bev.shape)}"
            )
        x = self.stem(bev.flatten(1, 2))
        deep = F.interpolate(self.down(x), size=x.shape[-2:], mode="nearest")
        return self.up(torch.cat((deep, x), dim=1))
