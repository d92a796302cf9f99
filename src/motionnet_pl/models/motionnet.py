"""The assembled network: a backbone followed by prediction heads (ARCHITECTURE.md, Model)."""

from __future__ import annotations

import torch
from torch import nn

from motionnet_pl.models.output import MotionNetOutput


class MotionNet(nn.Module):
    """``backbone(bev [B, T, Z, H, W]) -> [B, C, H, W]``, then ``heads(feat) -> MotionNetOutput``.

    The backbone exposes ``out_channels``; the heads must take that many input channels.
    """

    def __init__(self, backbone: nn.Module, heads: nn.Module):
        super().__init__()
        heads_in = getattr(heads, "in_channels", None)
        if heads_in is not None and heads_in != backbone.out_channels:
            raise ValueError(
                f"heads take {heads_in} channels but the backbone gives {backbone.out_channels}"
            )
        self.backbone = backbone
        self.heads = heads

    def forward(self, bev: torch.Tensor) -> MotionNetOutput:
        """``bev [B, T, Z, H, W]`` float, oldest frame first -> predictions (SPEC section 6)."""
        return self.heads(self.backbone(bev))
