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
    """

    disp: torch.Tensor
    cls: torch.Tensor
    state: torch.Tensor

    def absolute_disp(self) -> torch.Tensor:
        """[B, 20, 2, H, W] displacement from now to each future step (cumulative sum)."""
        return torch.cumsum(self.disp, dim=1)
