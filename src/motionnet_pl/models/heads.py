"""Prediction heads on the backbone feature map (SPEC section 3)."""

from __future__ import annotations

import torch
from torch import nn

from motionnet_pl.models.blocks import ConvBnReLU2d
from motionnet_pl.models.output import MotionNetOutput

# Logit gap of the constant state prediction when the state head is disabled.
_CONSTANT_LOGIT_MARGIN = 10.0


class PredictionHead(nn.Module):
    """``conv 3x3 + BN + ReLU`` (hidden) then ``conv 1x1`` (out):
    ``[B, C_in, H, W] -> [B, C_out, H, W]``."""

    def __init__(self, in_channels: int, hidden_channels: int, out_channels: int):
        super().__init__()
        self.hidden = ConvBnReLU2d(in_channels, hidden_channels)
        self.out = nn.Conv2d(hidden_channels, out_channels, kernel_size=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.out(self.hidden(x))


class MotionNetHeads(nn.Module):
    """Cell classification, motion state and motion heads.

    The motion head predicts ``2 * future_steps`` channels, step-major (channel ``2 * s + c`` is
    step ``s``, coordinate ``c``: 0 = x = axis H, 1 = y), as in the authors' release; they are
    the relative offsets between adjacent future steps.

    With ``relative=False`` the motion channels are read as the absolute displacement at each
    step (direct regression) and the output says so (``MotionNetOutput.relative``).

    With ``use_state=False`` there is no state head and ``state`` is a constant prediction of
    "moving" everywhere, so state-based jitter suppression leaves the motion untouched.

    ``forward(feat [B, C, H, W]) -> MotionNetOutput`` with ``disp [B, future_steps, 2, H, W]``,
    ``cls [B, num_classes, H, W]``, ``state [B, num_states, H, W]`` (logits).
    """

    def __init__(
        self,
        in_channels: int = 32,
        num_classes: int = 5,
        num_states: int = 2,
        future_steps: int = 20,
        hidden_channels: int = 32,
        use_state: bool = True,
        relative: bool = True,
    ):
        super().__init__()
        self.in_channels = in_channels
        self.relative = bool(relative)
        self.num_classes = num_classes
        self.num_states = num_states
        self.future_steps = future_steps
        self.cls = PredictionHead(in_channels, hidden_channels, num_classes)
        self.state = PredictionHead(in_channels, hidden_channels, num_states) if use_state else None
        self.motion = PredictionHead(in_channels, hidden_channels, 2 * future_steps)

    def forward(self, feat: torch.Tensor) -> MotionNetOutput:
        if feat.dim() != 4 or feat.shape[1] != self.in_channels:
            raise ValueError(
                f"MotionNetHeads expects features [B, {self.in_channels}, H, W], "
                f"got {list(feat.shape)}"
            )
        disp = self.motion(feat).unflatten(1, (self.future_steps, 2))
        if self.state is not None:
            state = self.state(feat)
        else:
            batch, _, height, width = feat.shape
            state = feat.new_zeros(batch, self.num_states, height, width)
            state[:, 1:] = _CONSTANT_LOGIT_MARGIN
        return MotionNetOutput(disp=disp, cls=self.cls(feat), state=state, relative=self.relative)
