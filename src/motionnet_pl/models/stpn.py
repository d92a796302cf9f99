"""Spatio-temporal pyramid network (STPN), the MotionNet backbone (SPEC section 3)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from motionnet_pl.models.blocks import (
    DecoderLevel,
    EncoderLevel,
    conv_stack,
    per_frame,
    temporal_max_pool,
)


class STPN(nn.Module):
    """Per-frame stem, an encoder pyramid whose levels may end in a temporal conv, and a decoder
    that upsamples and concatenates temporally max-pooled lateral features.

    Args:
        in_channels: height bins ``Z`` of the BEV input (13 by default).
        num_frames: input frames ``T``.
        channels: stem width, then the width of each encoder level (each halves H and W).
        temporal_kernels: per encoder level, the kernel of its temporal conv (0 = none). The
            default ``(3, 3, 0, 0)`` takes T 5 -> 3 -> 1 -> 1 -> 1 (the paper's middle fusion);
            ``(0, 0, 3, 3)`` is late fusion.
        convs_per_level: 2D convs in the stem and in every encoder and decoder level.

    ``forward(bev [B, T, Z, H, W]) -> [B, channels[0], H, W]``; H and W must be divisible by
    ``2 ** len(temporal_kernels)``.
    """

    def __init__(
        self,
        in_channels: int = 13,
        num_frames: int = 5,
        channels: Sequence[int] = (32, 64, 128, 256, 512),
        temporal_kernels: Sequence[int] = (3, 3, 0, 0),
        convs_per_level: int = 2,
    ):
        super().__init__()
        channels = tuple(int(c) for c in channels)
        temporal_kernels = tuple(int(k) for k in temporal_kernels)
        if len(temporal_kernels) != len(channels) - 1:
            raise ValueError(
                f"temporal_kernels needs one entry per encoder level ({len(channels) - 1} for "
                f"channels={channels}), got {temporal_kernels}"
            )
        sizes = [num_frames]
        for level, kernel in enumerate(temporal_kernels):
            if kernel < 0 or kernel > sizes[-1]:
                raise ValueError(
                    f"temporal_kernels[{level}] = {kernel} must be in [0, {sizes[-1]}] "
                    f"(frames left at that level, num_frames={num_frames})"
                )
            sizes.append(sizes[-1] - kernel + 1 if kernel > 0 else sizes[-1])

        self.in_channels = in_channels
        self.num_frames = num_frames
        self.channels = channels
        self.temporal_kernels = temporal_kernels
        self.temporal_sizes: tuple[int, ...] = tuple(sizes)
        """Frames after the stem and after each encoder level, e.g. (5, 3, 1, 1, 1)."""

        self.stem = conv_stack(in_channels, channels[0], convs_per_level)
        self.encoder = nn.ModuleList(
            EncoderLevel(c_in, c_out, kernel, convs_per_level)
            for c_in, c_out, kernel in zip(
                channels[:-1], channels[1:], temporal_kernels, strict=True
            )
        )
        # Decoder level d goes from width channels[-1 - d] up to channels[-2 - d].
        self.decoder = nn.ModuleList(
            DecoderLevel(deep, lateral, lateral, convs_per_level)
            for deep, lateral in zip(channels[:0:-1], channels[-2::-1], strict=True)
        )

    @property
    def out_channels(self) -> int:
        """Channels of the output feature map."""
        return self.channels[0]

    def forward(self, bev: torch.Tensor) -> torch.Tensor:
        """``bev [B, T, Z, H, W]`` (oldest frame first) -> features ``[B, C, H, W]``."""
        self._check_input(bev)
        x = per_frame(self.stem, bev)
        pyramid = [x]
        for level in self.encoder:
            x = level(x)
            pyramid.append(x)
        y = temporal_max_pool(pyramid[-1])
        for level, lateral in zip(self.decoder, reversed(pyramid[:-1]), strict=True):
            y = level(y, temporal_max_pool(lateral))
        return y

    def _check_input(self, bev: torch.Tensor) -> None:
        stride = 2 ** len(self.encoder)
        if (
            bev.dim() != 5
            or bev.shape[1] != self.num_frames
            or bev.shape[2] != self.in_channels
            or bev.shape[3] % stride
            or bev.shape[4] % stride
        ):
            raise ValueError(
                f"STPN expects bev [B, T={self.num_frames}, Z={self.in_channels}, H, W] with H "
                f"and W divisible by {stride}, got {list(bev.shape)}"
            )
