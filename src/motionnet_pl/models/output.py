"""The model output object (SPEC section 6)."""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass
class MotionNetOutput:
    """Network predictions for a batch.

    disp:  [B, 20, 2, H, W] relative offsets between adjacent future steps, as predicted
           (channel 0 is x = axis H); ``absolute_disp()`` gives the cumulative sum.
    cls:   [B, 5, H, W] class logits.
    state: [B, 2, H, W] motion-state logits (0 static, 1 moving).
    relative: True (default) when ``disp`` holds relative offsets; False when the head regresses
           the absolute displacement at each step directly (the paper's Table 6, row 2).
    """

    disp: torch.Tensor
    cls: torch.Tensor
    state: torch.Tensor
    relative: bool = True

    def absolute_disp(self) -> torch.Tensor:
        """[B, 20, 2, H, W] displacement from now to each future step, metres."""
        return torch.cumsum(self.disp, dim=1) if self.relative else self.disp

    def relative_disp(self) -> torch.Tensor:
        """[B, 20, 2, H, W] offsets between adjacent future steps (step 0: from now), metres."""
        if self.relative:
            return self.disp
        return torch.diff(self.disp, dim=1, prepend=torch.zeros_like(self.disp[:, :1]))

    def split(self, n: int) -> tuple[MotionNetOutput, MotionNetOutput]:
        """The first ``n`` clips of the batch and the rest, as two outputs (views, no copy)."""
        first = MotionNetOutput(self.disp[:n], self.cls[:n], self.state[:n], self.relative)
        rest = MotionNetOutput(self.disp[n:], self.cls[n:], self.state[n:], self.relative)
        return first, rest
