"""Spatio-temporal block types for the temporal slots of the STPN pyramid (paper, Table 5).

Every block has the constructor ``(in_channels, out_channels, temporal_kernel, num_convs=2,
stride=2)`` and maps ``[B, T, C_in, H, W] -> [B, T - k + 1, C_out, H / stride, W / stride]``
for ``k = temporal_kernel`` (oldest frame first): it replaces the 2D convs and the temporal
conv of one STC block (the paper: "we replace the 2D and pseudo-1D convolutions of STC with the
above operations, while keeping the other network components fixed"), so the temporal schedule
T1..T4 of the network is the same whatever the block.

- ``stc``: :class:`~motionnet_pl.models.blocks.EncoderLevel` (MotionNet): 2D convs, then one
  temporal conv ``(k, 1, 1)``.
- ``c3d``: full 3D convs ``3 x 3 x 3`` (Tran et al. 2015); the last one has temporal kernel
  ``k`` and no temporal padding.
- ``s3d``: separable 3D convs (Xie et al. 2018): each conv is a spatial ``1 x 3 x 3`` conv
  followed by a temporal ``kt x 1 x 1`` conv, each with BatchNorm and ReLU.
- ``tsm``: temporal shift module (Lin et al. 2019): before each 2D conv a fraction of the
  channels is shifted one frame forward and as many one frame backward in time (zero-padded);
  no temporal weights at all, so the frame count is reduced by a parameter-free temporal max
  pooling over ``k`` consecutive frames.
- ``cs3d``: channel-separated 3D convs (Tran et al. 2019, CSN, interaction-preserved form): each
  ``3 x 3 x 3`` conv becomes a pointwise ``1 x 1 x 1`` conv (channel interactions) followed by a
  depthwise ``kt x 3 x 3`` conv (spatio-temporal, one filter per channel).

In the 3D blocks every conv but the last keeps T (temporal kernel 3, padding 1); the last one
has temporal kernel ``k`` and no padding, like the STC temporal conv.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import nn

from motionnet_pl.models.blocks import ConvBnReLU2d, EncoderLevel, per_frame, relu

BlockFactory = Callable[..., nn.Module]
"""``factory(in_channels, out_channels, temporal_kernel, num_convs=2, stride=2) -> nn.Module``."""


def _check_frames(block: nn.Module, x: torch.Tensor, kernel: int) -> None:
    if x.dim() != 5 or x.shape[1] < kernel:
        raise ValueError(
            f"{type(block).__name__} with temporal kernel {kernel} needs [B, T >= {kernel}, C, H, "
            f"W], got {list(x.shape)}"
        )


def _check_kernel(kernel: int) -> int:
    kernel = int(kernel)
    if kernel < 1:
        raise ValueError(f"temporal_kernel of a spatio-temporal block must be >= 1, got {kernel}")
    return kernel


class ConvBnReLU3d(nn.Module):
    """``Conv3d -> BatchNorm3d -> ReLU`` on ``[B, C, T, H, W]`` (the layout of ``nn.Conv3d``)."""

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        kernel_size: tuple[int, int, int],
        stride: tuple[int, int, int] = (1, 1, 1),
        padding: tuple[int, int, int] = (0, 0, 0),
        groups: int = 1,
    ):
        super().__init__()
        self.conv = nn.Conv3d(
            in_channels, out_channels, kernel_size, stride=stride, padding=padding, groups=groups
        )
        self.bn = nn.BatchNorm3d(out_channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return relu(self.bn(self.conv(x)))


class _Conv3dBlock(nn.Module):
    """``num_convs`` units in a row on ``[B, T, C, H, W]``; unit ``j`` gets
    ``(c_in, c_out, temporal kernel, temporal padding, spatial stride)`` from ``make_unit``."""

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        temporal_kernel: int,
        num_convs: int,
        stride: int,
        make_unit: Callable[[int, int, int, int, int], nn.Module],
    ):
        super().__init__()
        self.temporal_kernel = _check_kernel(temporal_kernel)
        units = []
        for j in range(num_convs):
            last = j == num_convs - 1
            units.append(
                make_unit(
                    in_channels if j == 0 else out_channels,
                    out_channels,
                    self.temporal_kernel if last else 3,
                    0 if last else 1,
                    stride if j == 0 else 1,
                )
            )
        self.units = nn.Sequential(*units)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        _check_frames(self, x, self.temporal_kernel)
        return self.units(x.transpose(1, 2)).transpose(1, 2)


class C3DBlock(_Conv3dBlock):
    """Full 3D convs: ``kt x 3 x 3`` conv + BN + ReLU per unit (C3D)."""

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        temporal_kernel: int,
        num_convs: int = 2,
        stride: int = 2,
    ):
        def unit(c_in: int, c_out: int, kt: int, pt: int, s: int) -> nn.Module:
            return ConvBnReLU3d(c_in, c_out, (kt, 3, 3), (1, s, s), (pt, 1, 1))

        super().__init__(in_channels, out_channels, temporal_kernel, num_convs, stride, unit)


class S3DBlock(_Conv3dBlock):
    """Separable 3D convs: spatial ``1 x 3 x 3`` + BN + ReLU, then temporal ``kt x 1 x 1`` + BN +
    ReLU per unit (S3D)."""

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        temporal_kernel: int,
        num_convs: int = 2,
        stride: int = 2,
    ):
        def unit(c_in: int, c_out: int, kt: int, pt: int, s: int) -> nn.Module:
            return nn.Sequential(
                ConvBnReLU3d(c_in, c_out, (1, 3, 3), (1, s, s), (0, 1, 1)),
                ConvBnReLU3d(c_out, c_out, (kt, 1, 1), (1, 1, 1), (pt, 0, 0)),
            )

        super().__init__(in_channels, out_channels, temporal_kernel, num_convs, stride, unit)


class CS3DBlock(_Conv3dBlock):
    """Channel-separated 3D convs: pointwise ``1 x 1 x 1`` + BN + ReLU, then depthwise
    ``kt x 3 x 3`` (``groups = C_out``) + BN + ReLU per unit (CSN)."""

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        temporal_kernel: int,
        num_convs: int = 2,
        stride: int = 2,
    ):
        def unit(c_in: int, c_out: int, kt: int, pt: int, s: int) -> nn.Module:
            return nn.Sequential(
                ConvBnReLU3d(c_in, c_out, (1, 1, 1)),
                ConvBnReLU3d(c_out, c_out, (kt, 3, 3), (1, s, s), (pt, 1, 1), groups=c_out),
            )

        super().__init__(in_channels, out_channels, temporal_kernel, num_convs, stride, unit)


def temporal_shift(x: torch.Tensor, shift_div: int = 8) -> torch.Tensor:
    """TSM's bidirectional shift on ``x [B, T, C, H, W]``, same shape out.

    With ``f = C // shift_div``: channels ``[0, f)`` of frame ``t`` take frame ``t + 1``'s,
    channels ``[f, 2f)`` take frame ``t - 1``'s, the rest stay; frames shifted in from outside
    the clip are zeros.
    """
    fold = x.shape[2] // shift_div
    out = torch.zeros_like(x)
    out[:, :-1, :fold] = x[:, 1:, :fold]
    out[:, 1:, fold : 2 * fold] = x[:, :-1, fold : 2 * fold]
    out[:, :, 2 * fold :] = x[:, :, 2 * fold :]
    return out


def temporal_window_max(x: torch.Tensor, kernel: int) -> torch.Tensor:
    """Max over ``kernel`` consecutive frames, stride 1, no padding:
    ``[B, T, C, H, W] -> [B, T - kernel + 1, C, H, W]``."""
    return x.unfold(1, kernel, 1).amax(dim=-1)


class TSMBlock(nn.Module):
    """Temporal shift then 2D conv + BN + ReLU per unit (TSM, in-place shift), then a temporal
    max over ``k`` consecutive frames to reach the schedule's frame count.

    ``shift_div``: ``1 / shift_div`` of the channels is shifted each way (TSM's 1/8).
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        temporal_kernel: int,
        num_convs: int = 2,
        stride: int = 2,
        shift_div: int = 8,
    ):
        super().__init__()
        self.temporal_kernel = _check_kernel(temporal_kernel)
        self.shift_div = int(shift_div)
        self.convs = nn.ModuleList(
            ConvBnReLU2d(
                in_channels if j == 0 else out_channels,
                out_channels,
                stride=stride if j == 0 else 1,
            )
            for j in range(num_convs)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        _check_frames(self, x, self.temporal_kernel)
        for conv in self.convs:
            x = per_frame(conv, temporal_shift(x, self.shift_div))
        return temporal_window_max(x, self.temporal_kernel)


TEMPORAL_BLOCKS: dict[str, BlockFactory] = {
    "stc": EncoderLevel,
    "c3d": C3DBlock,
    "s3d": S3DBlock,
    "tsm": TSMBlock,
    "cs3d": CS3DBlock,
}
"""Block types by name; a config may also give any factory (``_target_`` + ``_partial_``)."""


def resolve_block(block: str | BlockFactory) -> BlockFactory:
    """A block factory from its name in :data:`TEMPORAL_BLOCKS` or the factory itself."""
    if callable(block):
        return block
    try:
        return TEMPORAL_BLOCKS[str(block).lower()]
    except KeyError:
        raise ValueError(
            f"unknown temporal block {block!r}; expected one of {sorted(TEMPORAL_BLOCKS)} or a "
            "factory (in_channels, out_channels, temporal_kernel, num_convs, stride) -> module"
        ) from None
