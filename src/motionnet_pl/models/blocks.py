"""Small building blocks of the spatio-temporal pyramid network (SPEC section 3).

Layouts: per-frame 2D features are ``[N, C, H, W]``; sequences of frames are ``[B, T, C, H, W]``
(oldest frame first), folded to ``[B * T, C, H, W]`` for 2D convolutions.

``relu`` and ``upsample2x`` are the blocks' ReLU and nearest x2 upsampling. Eagerly they are
``F.relu`` and ``F.interpolate``. While ``torch.compile`` traces a graph that autograd will
differentiate, they switch to forms with the same values and gradients that inductor's CPU code
runs faster in training. Inductor saves a ReLU's mask as a bool tensor and writes and reads it
through a slow generic vector path; ``relu`` instead takes its gradient from the sign of its
output, which is saved anyway. The upsampling's backward lowers to a scatter-add;
``upsample2x`` is a broadcast instead, so its backward is a sum over each 2 x 2 block.
(BENCHMARKS.md, "Training step".)
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def _tracing_for_autograd(x: torch.Tensor) -> bool:
    """Whether ``torch.compile`` (not ``torch.export``) traces ``x`` for a backward pass."""
    return (
        torch.compiler.is_compiling()
        and not torch.compiler.is_exporting()
        and torch.is_grad_enabled()
        and x.requires_grad
    )


class _ReLUFromOutput(torch.autograd.Function):
    """ReLU whose backward multiplies by the sign of its output (1 where ``x > 0``, else 0):
    the gradient of ``F.relu``, with no bool mask saved."""

    @staticmethod
    def forward(ctx, x: torch.Tensor) -> torch.Tensor:
        y = torch.relu(x)
        ctx.save_for_backward(y)
        return y

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> torch.Tensor:
        (y,) = ctx.saved_tensors
        return grad * torch.sign(y)


def relu(x: torch.Tensor) -> torch.Tensor:
    """``F.relu(x)``; under ``torch.compile`` for training the mask-free form (module docstring)."""
    return _ReLUFromOutput.apply(x) if _tracing_for_autograd(x) else F.relu(x)


def upsample2x(x: torch.Tensor) -> torch.Tensor:
    """Nearest x2 upsampling ``[N, C, H, W] -> [N, C, 2H, 2W]`` (``F.interpolate``); under
    ``torch.compile`` for training as a broadcast (module docstring)."""
    if not _tracing_for_autograd(x):
        return F.interpolate(x, scale_factor=2.0, mode="nearest")
    n, c, h, w = x.shape
    return x[:, :, :, None, :, None].expand(n, c, h, 2, w, 2).reshape(n, c, 2 * h, 2 * w)


class ConvBnReLU2d(nn.Module):
    """``conv k x k (padding k // 2, bias) -> BatchNorm2d -> ReLU`` on ``[N, C_in, H, W]``.

    Output ``[N, C_out, H / stride, W / stride]``.
    """

    def __init__(self, in_channels: int, out_channels: int, stride: int = 1, kernel_size: int = 3):
        super().__init__()
        self.conv = nn.Conv2d(
            in_channels, out_channels, kernel_size, stride=stride, padding=kernel_size // 2
        )
        self.bn = nn.BatchNorm2d(out_channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return relu(self.bn(self.conv(x)))


def conv_stack(
    in_channels: int, out_channels: int, num_convs: int, stride: int = 1
) -> nn.Sequential:
    """``num_convs`` ConvBnReLU2d in a row; only the first one changes channels and strides."""
    layers = [ConvBnReLU2d(in_channels, out_channels, stride=stride)]
    layers += [ConvBnReLU2d(out_channels, out_channels) for _ in range(num_convs - 1)]
    return nn.Sequential(*layers)


def per_frame(module: nn.Module, x: torch.Tensor) -> torch.Tensor:
    """Apply a 2D module to every frame: ``[B, T, C, H, W] -> [B, T, C', H', W']``."""
    batch, frames = x.shape[:2]
    return module(x.flatten(0, 1)).unflatten(0, (batch, frames))


def temporal_max_pool(x: torch.Tensor) -> torch.Tensor:
    """Global max over time: ``[B, T, C, H, W] -> [B, C, H, W]``."""
    return x.amax(dim=1)


class TemporalConvBnReLU(nn.Module):
    """Temporal convolution, kernel ``(k, 1, 1)``, no padding, then BatchNorm3d and ReLU.

    ``[B, T, C, H, W] -> [B, T - k + 1, C, H, W]``: output frame ``t`` mixes input frames
    ``t .. t + k - 1`` of the same cell.
    """

    def __init__(self, channels: int, kernel_size: int):
        super().__init__()
        if kernel_size < 1:
            raise ValueError(f"temporal kernel_size must be >= 1, got {kernel_size}")
        self.kernel_size = kernel_size
        self.conv = nn.Conv3d(channels, channels, kernel_size=(kernel_size, 1, 1))
        self.bn = nn.BatchNorm3d(channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.shape[1] < self.kernel_size:
            raise ValueError(
                f"temporal conv with kernel {self.kernel_size} needs at least that many frames, "
                f"got input [B, T, C, H, W] = {list(x.shape)}"
            )
        # A (k, 1, 1) kernel mixes frames of one cell only, so the Conv3d equals a 2D conv
        # with kernel (k, 1) on [B, C, T, H * W] (the same weights without the last axis).
        # With per-frame channels-last memory (B, T, H, W, C) that view is channels-last
        # itself, so oneDNN's 2D kernel runs without a copy (Conv3d on the transposed input
        # copied it to [B, C, T, H, W] first); the result is channels_last_3d for BatchNorm3d.
        height, width = x.shape[-2:]
        cells = x.permute(0, 2, 1, 3, 4).flatten(3)
        weight = self.conv.weight.squeeze(-1)
        y = F.conv2d(cells, weight, self.conv.bias).unflatten(3, (height, width))
        y = relu(self.bn(y))
        return y.permute(0, 2, 1, 3, 4)


class EncoderLevel(nn.Module):
    """One pyramid level: per-frame 2D convs (the first with stride ``stride``, 2 in the
    pyramid, 1 in the early-fusion blocks), then an optional temporal conv (an STC block when
    present).

    ``[B, T, C_in, H, W] -> [B, T', C_out, H / stride, W / stride]`` with ``T' = T - k + 1`` for a
    temporal kernel ``k`` and ``T' = T`` without one (``temporal_kernel = 0``).
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        temporal_kernel: int = 0,
        num_convs: int = 2,
        stride: int = 2,
    ):
        super().__init__()
        self.convs = conv_stack(in_channels, out_channels, num_convs, stride=stride)
        self.temporal = (
            TemporalConvBnReLU(out_channels, temporal_kernel) if temporal_kernel > 0 else None
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = per_frame(self.convs, x)
        if self.temporal is not None:
            x = self.temporal(x)
        return x


class DecoderLevel(nn.Module):
    """Nearest x2 upsampling of the deeper map, concatenation ``(upsampled, lateral)`` along
    channels, then 2D convs.

    ``deep [B, C_deep, H, W]``, ``lateral [B, C_lat, 2H, 2W] -> [B, C_out, 2H, 2W]``.
    """

    def __init__(
        self, deep_channels: int, lateral_channels: int, out_channels: int, num_convs: int = 2
    ):
        super().__init__()
        self.convs = conv_stack(deep_channels + lateral_channels, out_channels, num_convs)

    def forward(self, deep: torch.Tensor, lateral: torch.Tensor) -> torch.Tensor:
        up = upsample2x(deep)
        return self.convs(torch.cat((up, lateral), dim=1))


def check_bev_input(
    name: str, bev: torch.Tensor, num_frames: int, in_channels: int, stride: int
) -> None:
    """Refuse a ``bev`` that is not ``[B, num_frames, in_channels, H, W]`` with H, W divisible
    by ``stride`` (the backbone's total downsampling), naming the backbone and the shape."""
    if (
        bev.dim() != 5
        or bev.shape[1] != num_frames
        or bev.shape[2] != in_channels
        or bev.shape[3] % stride
        or bev.shape[4] % stride
    ):
        raise ValueError(
            f"{name} expects bev [B, T={num_frames}, Z={in_channels}, H, W] with H and W "
            f"divisible by {stride}, got {list(bev.shape)}"
        )
