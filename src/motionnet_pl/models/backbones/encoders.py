"""Input encoders and the input-grid adapter of the paper's Table 4, composed in front of a
backbone (the STPN) without touching it.

``InputAdapter(backbone, grid, input_voxel_scale, encoder)``:

    bev -> encoder (optional) -> [B, T, C, Hi, Wi] on the input grid
        -> to the target grid: space-to-depth by r when the input grid has r times more x/y
           cells (C -> C * r * r), nearest upsampling by r when it has r times fewer
        -> backbone(in_channels = C * r * r) -> [B, C_out, H, W]

Without an encoder the input is BEV occupancy ``[B, T, Zi, Hi, Wi]`` (C = Zi). The point
encoders read ``bev [B, T, P, 5]`` (x, y, z metres, intensity, 1 = point / 0 = padding; see
``motionnet_pl.data.representation``):

- ``VoxelEncoder`` (VoxelNet-style): per point (x, y, z, intensity, offsets to its voxel's mean)
  -> two voxel-feature-encoding layers (shared linear + norm + ReLU, max per voxel, the max
  concatenated back onto each point) -> max per voxel -> ``[B, T, Zi * C, Hi, Wi]``, the C
  features of every height bin as channels.
- ``PillarEncoder`` (PointPillars-style): per point (x, y, z, intensity, offsets to its pillar's
  mean, offsets to the pillar centre in x, y) -> shared linear + norm + ReLU -> max per pillar ->
  ``[B, T, C, Hi, Wi]``.

Points are grouped by sorting their flat voxel index, so no step depends on the number of
occupied voxels (no host sync). LayerNorm stands in for the papers' BatchNorm so that padding
points never enter normalisation statistics.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
import torch.nn.functional as F  # noqa: N812
from torch import nn

from motionnet_pl.data.grid import Grid
from motionnet_pl.data.representation import POINT_FEATURES, input_grid, xy_factor


def _grid(grid: Grid | dict) -> Grid:
    return grid if isinstance(grid, Grid) else Grid(**dict(grid))


class _PointGrouping(nn.Module):
    """Voxel ids of points on a grid of ``(Zi or 1, Hi, Wi)`` cells per frame."""

    def __init__(self, grid: Grid, pillars: bool):
        super().__init__()
        self.grid = grid
        self.pillars = pillars
        self.depth = 1 if pillars else grid.Z
        size = torch.tensor(grid.voxel_size, dtype=torch.float32)
        lower = torch.tensor(grid.lower, dtype=torch.float32)
        self.register_buffer("size", size, persistent=False)
        self.register_buffer("origin", torch.floor(lower / size), persistent=False)
        self.register_buffer("lower", lower, persistent=False)
        self.register_buffer("upper", torch.tensor(grid.upper, dtype=torch.float32), False)

    @property
    def cells(self) -> int:
        """Voxels per frame."""
        return self.depth * self.grid.H * self.grid.W

    def forward(self, points: torch.Tensor):
        """``points [B, T, P, 5]`` -> (flat voxel id per point [N] in ``[0, B*T*cells]``, the
        last id for padding / out-of-crop points; cell index (i, j, k) [N, 3]; point rows
        [N, 5]), with N = B*T*P."""
        b, t, p, _ = points.shape
        pts = points.reshape(-1, points.shape[-1])
        xyz = pts[:, :3]
        idx = (torch.floor(xyz / self.size) - self.origin).long()
        dims = torch.tensor([self.grid.H, self.grid.W, self.grid.Z], device=points.device)
        ok = (pts[:, 4] > 0.5) & ((xyz > self.lower) & (xyz < self.upper)).all(1)
        ok &= ((idx >= 0) & (idx < dims)).all(1)
        k = torch.zeros_like(idx[:, 2]) if self.pillars else idx[:, 2]
        frame = torch.arange(b * t, device=points.device).repeat_interleave(p)
        flat = ((frame * self.depth + k) * self.grid.H + idx[:, 0]) * self.grid.W + idx[:, 1]
        trash = b * t * self.cells
        return torch.where(ok, flat, torch.full_like(flat, trash)), idx, pts


def _segments(flat: torch.Tensor) -> torch.Tensor:
    """Per element of ``flat`` [N], a group id in [0, N) shared by equal values."""
    sorted_ids, order = torch.sort(flat)
    new = torch.ones_like(sorted_ids, dtype=torch.long)
    new[1:] = (sorted_ids[1:] != sorted_ids[:-1]).long()
    seg = torch.empty_like(order)
    seg[order] = torch.cumsum(new, 0) - 1
    return seg


def _segment_mean(x: torch.Tensor, seg: torch.Tensor) -> torch.Tensor:
    """Mean of rows ``x [N, D]`` per group ``seg [N]``, gathered back to each row."""
    total = x.new_zeros((x.shape[0], x.shape[1])).index_add_(0, seg, x)
    count = x.new_zeros(x.shape[0]).index_add_(0, seg, torch.ones_like(x[:, 0]))
    return (total / count.clamp(min=1)[:, None])[seg]


def _segment_max(x: torch.Tensor, seg: torch.Tensor) -> torch.Tensor:
    """Max of rows ``x [N, D]`` (>= 0, after ReLU) per group, gathered back to each row."""
    out = x.new_zeros(x.shape).scatter_reduce_(0, seg[:, None].expand_as(x), x, "amax")
    return out[seg]


def _dense(x: torch.Tensor, flat: torch.Tensor, slots: int) -> torch.Tensor:
    """Max of rows ``x [N, C]`` (>= 0) into ``slots`` voxels by ``flat`` (the extra last id,
    padding, is dropped) -> ``[slots, C]``."""
    out = x.new_zeros((slots + 1, x.shape[1]))
    out.scatter_reduce_(0, flat[:, None].expand_as(x), x, "amax")
    return out[:-1]


def _linear(c_in: int, c_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(c_in, c_out, bias=False), nn.LayerNorm(c_out), nn.ReLU())


def _check_points(name: str, points: torch.Tensor) -> None:
    if points.dim() != 4 or points.shape[-1] != POINT_FEATURES:
        raise ValueError(
            f"{name} expects points [B, T, P, {POINT_FEATURES}] (data.representation=voxel or "
            f"pillar), got {list(points.shape)}"
        )


class VoxelEncoder(nn.Module):
    """VoxelNet-style voxel feature encoder: ``points [B, T, P, 5] -> [B, T, Zi * C, Hi, Wi]``.

    ``grid`` is the target grid, ``input_voxel_scale`` gives the voxels (the input grid);
    ``hidden_channels`` is the width of the first VFE layer, ``channels`` (C) the features per
    voxel.
    """

    def __init__(
        self,
        grid: Grid | dict,
        input_voxel_scale: Sequence[float] = (1.0, 1.0, 1.0),
        hidden_channels: int = 16,
        channels: int = 4,
    ):
        super().__init__()
        self.grid = input_grid(_grid(grid), input_voxel_scale)
        self.group = _PointGrouping(self.grid, pillars=False)
        self.channels = int(channels)
        self.vfe1 = _linear(7, hidden_channels)
        self.vfe2 = _linear(2 * hidden_channels, self.channels)

    @property
    def out_channels(self) -> int:
        return self.grid.Z * self.channels

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        _check_points("VoxelEncoder", points)
        b, t = points.shape[:2]
        g = self.grid
        flat, _, pts = self.group(points)
        seg = _segments(flat)
        xyz = pts[:, :3]
        x = torch.cat([xyz, pts[:, 3:4], xyz - _segment_mean(xyz, seg)], dim=1)
        h = self.vfe1(x)
        h = self.vfe2(torch.cat([h, _segment_max(h, seg)], dim=1))
        dense = _dense(h, flat, b * t * self.group.cells)  # [(B T Zi Hi Wi), C]
        dense = dense.view(b, t, g.Z, g.H, g.W, self.channels).permute(0, 1, 2, 5, 3, 4)
        return dense.reshape(b, t, g.Z * self.channels, g.H, g.W)


class PillarEncoder(nn.Module):
    """PointPillars-style pillar encoder: ``points [B, T, P, 5] -> [B, T, C, Hi, Wi]``."""

    def __init__(
        self,
        grid: Grid | dict,
        input_voxel_scale: Sequence[float] = (1.0, 1.0, 1.0),
        channels: int = 32,
    ):
        super().__init__()
        self.grid = input_grid(_grid(grid), input_voxel_scale)
        self.group = _PointGrouping(self.grid, pillars=True)
        self.channels = int(channels)
        self.pfn = _linear(9, self.channels)
        sx, sy, _ = self.grid.voxel_size
        self.register_buffer("cell", torch.tensor([sx, sy], dtype=torch.float32), False)

    @property
    def out_channels(self) -> int:
        return self.channels

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        _check_points("PillarEncoder", points)
        b, t = points.shape[:2]
        g = self.grid
        flat, idx, pts = self.group(points)
        seg = _segments(flat)
        xyz = pts[:, :3]
        centre = (idx[:, :2] + self.group.origin[:2] + 0.5) * self.cell
        x = torch.cat([xyz, pts[:, 3:4], xyz - _segment_mean(xyz, seg), xyz[:, :2] - centre], dim=1)
        dense = _dense(self.pfn(x), flat, b * t * self.group.cells)  # [(B T Hi Wi), C]
        return dense.view(b, t, g.H, g.W, self.channels).permute(0, 1, 4, 2, 3)


class InputAdapter(nn.Module):
    """An optional encoder, then the input grid onto the target grid, then the backbone.

    Args:
        backbone: a callable taking ``in_channels=`` and returning the backbone module (a Hydra
            ``_partial_`` of e.g. ``STPN``), or a module already built with the right
            ``in_channels``.
        grid: the target grid (the output is ``grid.H x grid.W``).
        input_voxel_scale: input voxel = ``grid.voxel_size`` x these factors.
        encoder: a point encoder with ``out_channels``; None reads BEV occupancy.

    ``forward(bev) -> [B, backbone.out_channels, H, W]``.
    """

    def __init__(
        self,
        backbone: Callable[..., nn.Module] | nn.Module,
        grid: Grid | dict,
        input_voxel_scale: Sequence[float] = (1.0, 1.0, 1.0),
        encoder: nn.Module | None = None,
    ):
        super().__init__()
        self.grid = _grid(grid)
        self.input_grid = input_grid(self.grid, input_voxel_scale)
        self.down, self.up = xy_factor(self.grid, self.input_grid)
        self.encoder = encoder
        per_cell = encoder.out_channels if encoder is not None else self.input_grid.Z
        self.in_channels = per_cell * self.down * self.down
        self.backbone = (
            backbone if isinstance(backbone, nn.Module) else backbone(in_channels=self.in_channels)
        )

    @property
    def out_channels(self) -> int:
        return self.backbone.out_channels

    def to_target_grid(self, x: torch.Tensor) -> torch.Tensor:
        """``[B, T, C, Hi, Wi]`` on the input grid -> ``[B, T, C * down^2, H, W]``."""
        b, t = x.shape[:2]
        x = x.flatten(0, 1)
        if self.down > 1:
            x = F.pixel_unshuffle(x, self.down)
        elif self.up > 1:
            x = F.interpolate(x, scale_factor=self.up, mode="nearest")
        return x.view(b, t, *x.shape[1:])

    def forward(self, bev: torch.Tensor) -> torch.Tensor:
        x = self.encoder(bev) if self.encoder is not None else bev
        g = self.input_grid
        if self.encoder is None and (bev.dim() != 5 or tuple(bev.shape[2:]) != (g.Z, g.H, g.W)):
            raise ValueError(
                f"InputAdapter expects BEV occupancy [B, T, Z={g.Z}, H={g.H}, W={g.W}] on the "
                f"input grid (voxel {g.voxel_size}), got {list(bev.shape)}"
            )
        return self.backbone(self.to_target_grid(x))
