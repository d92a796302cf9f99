"""Spatio-temporal pyramid network (STPN), the MotionNet backbone (SPEC section 3).

Temporal fusion (paper, Table 5) is where the frames are fused: T1..T4 are the frames left after
encoder levels 1..4 (the paper's notation), for ``num_frames = 5``:

| fusion | temporal convs | T1, T2, T3, T4 |
|---|---|---|
| ``early`` | two STC blocks without downsampling before the pyramid | 1, 1, 1, 1 |
| ``mid`` (default) | in levels 1 and 2 | 3, 1, 1, 1 |
| ``late`` | in levels 3 and 4 | 5, 5, 3, 1 |

Frame count rule (paper, Table 2): the two temporal slots of the chosen fusion share the
reduction from ``num_frames`` to 1 as evenly as possible, the earlier slot taking the larger
half: slot kernels ``k = r + 1`` with ``r = ceil((T - 1) / 2)`` then ``floor((T - 1) / 2)``
(:func:`fusion_kernels`). T = 2..7 gives (2, 1), (2, 2), (3, 2), (3, 3), (4, 3), (4, 4); a
kernel 1 is a temporal conv that keeps T (a per-cell channel mix), so every frame count has the
same modules. Explicit ``temporal_kernels`` that do not end at T = 1 are refused.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from motionnet_pl.models.backbones.temporal import BlockFactory, resolve_block
from motionnet_pl.models.blocks import (
    DecoderLevel,
    EncoderLevel,
    check_bev_input,
    conv_stack,
    per_frame,
    temporal_max_pool,
)

FUSIONS = ("early", "mid", "late")
EARLY_BLOCKS = 2
"""STC blocks without downsampling before the pyramid in early fusion."""


def split_reduction(num_frames: int, slots: int) -> tuple[int, ...]:
    """Temporal kernels of ``slots`` consecutive no-padding temporal convs that take
    ``num_frames`` frames to 1, sharing the reduction as evenly as possible, earlier first.

    ``split_reduction(5, 2) == (3, 3)``, ``split_reduction(4, 2) == (3, 2)``.
    """
    if num_frames < 1:
        raise ValueError(f"num_frames must be >= 1, got {num_frames}")
    if slots < 1:
        raise ValueError(f"need at least one temporal slot to fuse {num_frames} frames")
    base, extra = divmod(num_frames - 1, slots)
    return tuple(base + (1 if i < extra else 0) + 1 for i in range(slots))


def fusion_kernels(
    fusion: str, num_frames: int, num_levels: int = 4
) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """``(early_kernels, temporal_kernels)`` of a fusion preset for ``num_frames`` frames and a
    pyramid of ``num_levels`` encoder levels (0 = no temporal conv at that level)."""
    if fusion not in FUSIONS:
        raise ValueError(f"unknown fusion {fusion!r}; expected one of {FUSIONS}")
    if fusion == "early":
        return split_reduction(num_frames, EARLY_BLOCKS), (0,) * num_levels
    slots = min(2, num_levels)
    kernels = split_reduction(num_frames, slots)
    pad = (0,) * (num_levels - slots)
    return (), (kernels + pad if fusion == "mid" else pad + kernels)


class STPN(nn.Module):
    """Per-frame stem, optional early-fusion blocks, an encoder pyramid whose levels may end in
    a temporal block, and a decoder that upsamples and concatenates temporally max-pooled
    lateral features.

    Args:
        in_channels: height bins ``Z`` of the BEV input (13 by default).
        num_frames: input frames ``T``.
        channels: stem width, then the width of each encoder level (each halves H and W).
        temporal_kernels: per encoder level, the kernel of its temporal block (0 = none).
            ``None`` (default): derived from ``fusion`` and ``num_frames`` (module docstring);
            for 5 frames ``(3, 3, 0, 0)`` (mid) or ``(0, 0, 3, 3)`` (late).
        convs_per_level: 2D convs in the stem and in every encoder and decoder level.
        fusion: ``"early"``, ``"mid"`` or ``"late"`` (module docstring).
        block: the spatio-temporal block of the levels with a temporal kernel and of the early
            blocks: a name of ``temporal.TEMPORAL_BLOCKS`` (``stc``, ``c3d``, ``s3d``, ``tsm``,
            ``cs3d``) or a factory with their constructor signature.
        early_kernels: temporal kernels of the early-fusion blocks; ``None``: derived from
            ``fusion`` (two blocks for early fusion, none otherwise).

    ``forward(bev [B, T, Z, H, W]) -> [B, channels[0], H, W]``; H and W must be divisible by
    ``2 ** len(temporal_kernels)``.

    ``frame_by_frame`` (attribute, default False; ``compile_for_inference(frame_by_frame=True)``
    sets it): in eval mode, run the frames one at a time through the stem and the first level's
    2D convs and keep the stem's temporal max as a running maximum, instead of one batch of
    B * T frames. The values are the same (eval-mode BatchNorm uses its running statistics, so
    no frame sees another). Each frame's maps then stay in cache and the stacked
    full-resolution stem output is never written: faster on a CPU whose caches other processes
    contend for, slower on a quiet one (BENCHMARKS.md). It has no effect in training mode, with
    early-fusion blocks, or when the first level is not an STC block.
    """

    def __init__(
        self,
        in_channels: int = 13,
        num_frames: int = 5,
        channels: Sequence[int] = (32, 64, 128, 256, 512),
        temporal_kernels: Sequence[int] | None = None,
        convs_per_level: int = 2,
        fusion: str = "mid",
        block: str | BlockFactory = "stc",
        early_kernels: Sequence[int] | None = None,
    ):
        super().__init__()
        channels = tuple(int(c) for c in channels)
        num_frames = int(num_frames)
        auto_early, auto_kernels = fusion_kernels(fusion, num_frames, len(channels) - 1)
        temporal_kernels = auto_kernels if temporal_kernels is None else temporal_kernels
        early_kernels = auto_early if early_kernels is None else early_kernels
        temporal_kernels = tuple(int(k) for k in temporal_kernels)
        early_kernels = tuple(int(k) for k in early_kernels)
        if len(temporal_kernels) != len(channels) - 1:
            raise ValueError(
                f"temporal_kernels needs one entry per encoder level ({len(channels) - 1} for "
                f"channels={channels}), got {temporal_kernels}"
            )
        sizes = [num_frames]
        named = [(f"early_kernels[{i}]", k) for i, k in enumerate(early_kernels)]
        named += [(f"temporal_kernels[{i}]", k) for i, k in enumerate(temporal_kernels)]
        for name, kernel in named:
            if kernel < 0 or kernel > sizes[-1] or (kernel == 0 and name.startswith("early")):
                low = 1 if name.startswith("early") else 0
                raise ValueError(
                    f"{name} = {kernel} must be in [{low}, {sizes[-1]}] "
                    f"(frames left at that level, num_frames={num_frames})"
                )
            sizes.append(sizes[-1] - kernel + 1 if kernel > 0 else sizes[-1])
        if sizes[-1] != 1:
            raise ValueError(
                f"temporal_kernels={temporal_kernels} with early_kernels={early_kernels} leave "
                f"{sizes[-1]} of num_frames={num_frames} frames after the last level, expected 1; "
                "leave temporal_kernels unset to derive them from num_frames and fusion"
            )

        self.in_channels = in_channels
        self.num_frames = num_frames
        self.channels = channels
        self.fusion = fusion
        self.temporal_kernels = temporal_kernels
        self.early_kernels = early_kernels
        self.temporal_sizes: tuple[int, ...] = tuple(sizes)
        """Frames after the stem, after each early block and after each encoder level, e.g.
        (5, 3, 1, 1, 1) for mid fusion, (5, 3, 1, 1, 1, 1, 1) for early fusion."""

        factory = resolve_block(block)
        self.stem = conv_stack(in_channels, channels[0], convs_per_level)
        self.early = nn.ModuleList(
            factory(channels[0], channels[0], kernel, convs_per_level, stride=1)
            for kernel in early_kernels
        )
        self.encoder = nn.ModuleList(
            factory(c_in, c_out, kernel, convs_per_level)
            if kernel > 0
            else EncoderLevel(c_in, c_out, 0, convs_per_level)
            for c_in, c_out, kernel in zip(
                channels[:-1], channels[1:], temporal_kernels, strict=True
            )
        )
        # Decoder level d goes from width channels[-1 - d] up to channels[-2 - d].
        self.decoder = nn.ModuleList(
            DecoderLevel(deep, lateral, lateral, convs_per_level)
            for deep, lateral in zip(channels[:0:-1], channels[-2::-1], strict=True)
        )
        self.frame_by_frame = False

    @property
    def level_frames(self) -> tuple[int, ...]:
        """T1..T4 of the paper: frames after each encoder level."""
        return self.temporal_sizes[-len(self.encoder) :]

    @property
    def out_channels(self) -> int:
        """Channels of the output feature map."""
        return self.channels[0]

    def forward(self, bev: torch.Tensor) -> torch.Tensor:
        """``bev [B, T, Z, H, W]`` (oldest frame first) -> features ``[B, C, H, W]``."""
        self._check_input(bev)
        # pyramid: the input of every encoder level, then the last level's output. The
        # frame-by-frame order gives the stem's already max-pooled over time ([B, C, H, W]).
        if self.runs_frame_by_frame:
            stem_max, x = self._stem_and_first_level(bev)
            pyramid, levels = [stem_max, x], self.encoder[1:]
        else:
            x = per_frame(self.stem, bev)
            for block in self.early:
                x = block(x)
            pyramid, levels = [x], self.encoder
        for level in levels:
            x = level(x)
            pyramid.append(x)
        y = temporal_max_pool(pyramid[-1])
        for level, lateral in zip(self.decoder, reversed(pyramid[:-1]), strict=True):
            y = level(y, lateral if lateral.dim() == 4 else temporal_max_pool(lateral))
        return y

    @property
    def runs_frame_by_frame(self) -> bool:
        """Whether ``forward`` takes the frame-by-frame order now (class docstring)."""
        return (
            self.frame_by_frame
            and not self.training
            and not self.early
            and type(self.encoder[0]) is EncoderLevel
        )

    def _stem_and_first_level(self, bev: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Eval mode, one frame at a time: the stem's output max-pooled over time
        ``[B, C0, H, W]`` and the first level's output ``[B, T1, C1, H / 2, W / 2]``."""
        first = self.encoder[0]
        stem_max, frames = None, []
        for t in range(bev.shape[1]):
            stem = self.stem(bev[:, t])
            stem_max = stem if stem_max is None else torch.maximum(stem_max, stem)
            frames.append(first.convs(stem))
        x = torch.stack(frames, dim=1)
        if first.temporal is not None:
            x = first.temporal(x)
        return stem_max, x

    def _check_input(self, bev: torch.Tensor) -> None:
        check_bev_input("STPN", bev, self.num_frames, self.in_channels, 2 ** len(self.encoder))
