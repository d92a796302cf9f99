"""The model output object (SPEC section 6), and the cumulative sum over its steps."""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch


def _accumulator(dtype: torch.dtype) -> torch.dtype:
    """The type ``torch.cumsum`` accumulates ``dtype`` in on a CPU (ATen's ``acc_type``)."""
    return torch.float64 if dtype in (torch.float32, torch.float64) else torch.float32


def _running_sum(x: torch.Tensor, reverse: bool) -> torch.Tensor:
    out = torch.empty_like(x, memory_format=torch.contiguous_format)
    acc = None
    steps = range(x.shape[1] - 1, -1, -1) if reverse else range(x.shape[1])
    for s in steps:
        acc = x[:, s].to(_accumulator(x.dtype)) if acc is None else acc.add_(x[:, s])
        out[:, s].copy_(acc)
    return out


class _CumsumSteps(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x: torch.Tensor) -> torch.Tensor:
        return _running_sum(x, reverse=False)

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> torch.Tensor:
        return _running_sum(grad, reverse=True)


def cumsum_steps(x: torch.Tensor) -> torch.Tensor:
    """``torch.cumsum(x, dim=1)`` for ``x [B, S, ...]`` with few steps, bit for bit (the same
    sequential sums in the same accumulator type, forward and backward), as one addition per
    step over whole slices: ATen's CPU cumsum walks the tensor element by element along the
    steps and is 2-4x slower on the displacement fields (BENCHMARKS.md, "Training step").
    Off the CPU and under ``torch.compile``, ``torch.cumsum`` itself."""
    if x.device.type != "cpu" or torch.compiler.is_compiling() or x.dim() < 2:
        return torch.cumsum(x, dim=1)
    return _CumsumSteps.apply(x)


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
        return cumsum_steps(self.disp) if self.relative else self.disp

    def relative_disp(self) -> torch.Tensor:
        """[B, 20, 2, H, W] offsets between adjacent future steps (step 0: from now), metres."""
        if self.relative:
            return self.disp
        return torch.diff(self.disp, dim=1, prepend=torch.zeros_like(self.disp[:, :1]))

    def contiguous(self) -> MotionNetOutput:
        """The same output with each tensor in contiguous (NCHW) memory, e.g. after a
        channels-last network: the loss terms' element-wise passes run faster on it."""
        return replace(
            self,
            disp=self.disp.contiguous(),
            cls=self.cls.contiguous(),
            state=self.state.contiguous(),
        )

    def split(self, n: int) -> tuple[MotionNetOutput, MotionNetOutput]:
        """The first ``n`` clips of the batch and the rest, as two outputs (views, no copy)."""
        first = MotionNetOutput(self.disp[:n], self.cls[:n], self.state[:n], self.relative)
        rest = MotionNetOutput(self.disp[n:], self.cls[n:], self.state[n:], self.relative)
        return first, rest
