"""The Static Model baseline of the paper's Table 1: nothing moves."""

from __future__ import annotations

import torch
from torch import nn

from motionnet_pl.models.output import MotionNetOutput


class StaticModel(nn.Module):
    """Predicts zero motion everywhere, background class and static state.

    Same forward signature as ``MotionNet``: ``bev [B, T, Z, H, W] -> MotionNetOutput`` with
    ``disp [B, future_steps, 2, H, W]`` all zero, ``cls [B, num_classes, H, W]`` logits with
    ``logit_margin`` on class 0 (background) and 0 elsewhere, ``state [B, num_states, H, W]`` the
    same on state 0 (static). Holds one dummy parameter, used with weight 0, so optimizers and
    ``backward()`` work when it stands in for a trained network.
    """

    def __init__(
        self,
        num_classes: int = 5,
        num_states: int = 2,
        future_steps: int = 20,
        logit_margin: float = 10.0,
    ):
        super().__init__()
        self.num_classes = num_classes
        self.num_states = num_states
        self.future_steps = future_steps
        self.logit_margin = logit_margin
        self.dummy = nn.Parameter(torch.zeros(()))

    def forward(self, bev: torch.Tensor) -> MotionNetOutput:
        if bev.dim() != 5:
            raise ValueError(f"StaticModel expects bev [B, T, Z, H, W], got {list(bev.shape)}")
        batch, _, _, height, width = bev.shape
        # Multiplying by 0 keeps the outputs exact while connecting them to the parameter.
        zero = self.dummy * 0.0
        disp = bev.new_zeros(batch, self.future_steps, 2, height, width) + zero
        cls = bev.new_zeros(batch, self.num_classes, height, width) + zero
        state = bev.new_zeros(batch, self.num_states, height, width) + zero
        cls[:, 0] += self.logit_margin
        state[:, 0] += self.logit_margin
        return MotionNetOutput(disp=disp, cls=cls, state=state)
