"""The spatio-temporal consistency terms of MotionNet (paper section 3.4, SPEC section 4).

All three act on the predicted RELATIVE offsets ``outputs.relative_disp() [B, S, 2, H, W]``
(metres, S = 20 steps, channel 0 = x = axis H) and use the batch keys of ARCHITECTURE.md
"Batches": ``instance [B, H, W]`` (scene-global ids, 0 none, shared by the two clips of a train
pair), ``cat [B, 5, H, W]``, ``non_empty [B, H, W]``, ``sensor_to_global [B, 4, 4]``. The second
clip of a pair (0.05 s later) is ``batch["pair"]`` with its predictions in
``batch["pair"]["outputs"]``.

Everything is vectorised over batch and instances: the cells of all clips are sorted once by
(sample, instance), and per-instance sums are segment reductions (``index_add_``) over that
order. Shapes never depend on the data, so nothing synchronises host and device.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch
import torch.nn.functional as F

from motionnet_pl.data.grid import Grid
from motionnet_pl.losses.base import LossTerm, check_shape
from motionnet_pl.models.output import MotionNetOutput, cumsum_steps


def _pair_of(term: LossTerm, batch: dict[str, Any]) -> tuple[dict[str, Any], MotionNetOutput]:
    """The second clip's batch and predictions, or a clear error naming the missing key."""
    pair = batch.get("pair")
    if pair is None or "outputs" not in pair:
        raise ValueError(
            f"loss term {term.name!r} needs train pairs: batch['pair'] with "
            "batch['pair']['outputs'] (set data.pairs=true)"
        )
    return pair, pair["outputs"]


def compact_segments(device: torch.device) -> bool:
    """Whether the segment tables keep only instance cells (on a CPU) or every cell (on an
    accelerator, where sizing them by the data would synchronise host and device)."""
    return device.type == "cpu"


class _Segments:
    """The cells of C clips of a batch grouped by (sample, instance) and by (.., clip).

    ``instance``: int [C, B, H, W] (0 = no instance). The cells, flattened in (b, c, h, w) order,
    are stably sorted by (b, instance), so inside a group the clips come in order and each
    clip's cells in raster order (``h * W + w``, the authors' "adjacent in index"). A segment is
    one (b, instance, clip) run of that order.

    On a CPU only the cells of real instances (id > 0) are kept, elsewhere all cells
    (``compact_segments``). Attributes (M = the number of kept cells; segment tables have M
    rows, rows past the last segment and background segments have count 0):
        order:   [M] flat (b, c, h, w) index of each sorted position.
        seg:     [M] segment id of each sorted position.
        same:    [M - 1] True where sorted positions k and k + 1 are in the same segment of a
                 real instance (the index-adjacent pairs).
        count:   [M] number of cells per segment (0 for unused rows).
        clip:    [M] clip index of each segment.
        group:   [M] (b, instance) group id of each segment.
    """

    def __init__(self, instance: torch.Tensor) -> None:
        c, b, h, w = instance.shape
        flat = instance.permute(1, 0, 2, 3).reshape(-1).long()  # (b, c, h, w) order
        device = flat.device
        if compact_segments(device):
            # Only instance cells take part: background cells are most of the grid, and
            # sorting and gathering them cost most of the term's time on a CPU. (Their number
            # sizes the tables: a host-device sync, free on a CPU.)
            cells = torch.nonzero(flat > 0).squeeze(1)
        else:
            # Every cell, so that no size depends on the data (no sync on a GPU): background
            # cells form segments with count 0, which every term skips.
            cells = torch.arange(flat.numel(), device=device)
        inst = flat[cells]
        m = inst.numel()
        self.empty = m == 0
        sample = torch.div(cells, c * h * w, rounding_mode="floor")
        if self.empty:  # no instance anywhere: empty tables, the terms give 0
            e = torch.zeros(0, dtype=torch.long, device=device)
            self.order = self.seg = self.count = self.clip = self.group = e
            self.same = torch.zeros(0, dtype=torch.bool, device=device)
            return
        # (sample, instance) as one int64 key; the bound stays a tensor.
        key = sample * (inst.max() + 1) + inst
        key_sorted, order = torch.sort(key, stable=True)
        order = cells[order]
        clip_sorted = torch.div(order, h * w, rounding_mode="floor") % c
        inst_sorted = flat[order]
        new_group = key_sorted[1:] != key_sorted[:-1]
        new_seg = new_group | (clip_sorted[1:] != clip_sorted[:-1])
        zero = torch.zeros(1, dtype=torch.long, device=device)
        group = torch.cat([zero, torch.cumsum(new_group.long(), 0)])
        seg = torch.cat([zero, torch.cumsum(new_seg.long(), 0)])
        real = inst_sorted > 0
        self.order = order
        self.seg = seg
        self.same = ~new_seg & real[1:]
        self.count = torch.zeros(m, dtype=torch.long, device=device).index_add_(0, seg, real.long())
        self.clip = torch.zeros(m, dtype=torch.long, device=device).index_copy_(0, seg, clip_sorted)
        self.group = torch.full((m,), -1, dtype=torch.long, device=device).index_copy_(
            0, seg, group
        )

    def both_clips(self) -> torch.Tensor:
        """[M] bool: segment s is clip 0 of an instance whose clip-1 segment is s + 1."""
        nxt = torch.cat([self.group[1:], self.group.new_full((1,), -2)])
        nxt_clip = torch.cat([self.clip[1:], self.clip.new_zeros(1)])
        nxt_count = torch.cat([self.count[1:], self.count.new_zeros(1)])
        return ((self.count > 0) & (self.clip == 0) & (nxt == self.group) & (nxt_clip == 1)) & (
            nxt_count > 0
        )

    def sorted_values(self, clips: Sequence[torch.Tensor]) -> torch.Tensor:
        """The C clips' fields ``[B, S, 2, H, W]`` -> ``[M, S * 2]`` fp32 in sorted order.

        Gathered from each field where it lies: stacking the clips and laying the cells out as
        rows first would copy every cell, and most cells are background."""
        c = len(clips)
        b, s, two, h, w = clips[0].shape
        order = self.order
        sample = torch.div(order, c * h * w, rounding_mode="floor")
        clip = torch.div(order, h * w, rounding_mode="floor") % c
        row, col = torch.div(order % (h * w), w, rounding_mode="floor"), order % w
        vals = clips[0][sample, :, :, row, col]  # [M, S, 2]
        for k in range(1, c):
            vals = torch.where((clip == k)[:, None, None], clips[k][sample, :, :, row, col], vals)
        return vals.reshape(-1, s * two).float()


def _stack_clips(term: LossTerm, outputs: MotionNetOutput, batch: dict[str, Any], pairs: bool):
    """The relative offsets ``[B, S, 2, H, W]`` of each clip used (a list of C) and their
    instance maps ``[C, B, H, W]``."""
    rel = outputs.relative_disp()
    b, s, _, h, w = rel.shape
    check_shape(term.name, "outputs.disp", rel, (b, s, 2, h, w))
    check_shape(term.name, "batch['instance']", batch["instance"], (b, h, w))
    rels, insts = [rel], [batch["instance"]]
    if pairs:
        pair, pair_out = _pair_of(term, batch)
        rel2 = pair_out.relative_disp()
        check_shape(term.name, "batch['pair']['outputs'].disp", rel2, (b, s, 2, h, w))
        check_shape(term.name, "batch['pair']['instance']", pair["instance"], (b, h, w))
        rels.append(rel2)
        insts.append(pair["instance"])
    return rels, torch.stack(insts)


class SpatialConsistencyLoss(LossTerm):
    """L_s (alpha = 15): motions of index-adjacent cells of one instance should agree.

    Per instance and clip, the cells in raster order (``h * W + w``) form consecutive pairs;
    the instance's value is the smooth L1 (beta 1) between the relative offsets of each pair,
    averaged over pairs, steps and the two coordinates (0 for an instance with one cell).
    With ``pairs=True`` (the authors' setting) both clips of a train pair count: the term is
    the sum of the two clips' values per instance, averaged over the instances present in both
    clips. With ``pairs=False`` only the batch's own clip counts, averaged over its instances.
    0 when there is no such instance.
    """

    def __init__(
        self,
        weight: float = 15.0,
        pairs: bool = True,
        name: str = "spatial",
        task: str | None = None,
    ) -> None:
        super().__init__(name, weight, task)
        self.pairs = bool(pairs)
        self.needs_pair = self.pairs

    def forward(self, outputs: MotionNetOutput, batch: dict[str, Any]) -> torch.Tensor:
        rel, inst = _stack_clips(self, outputs, batch, self.pairs)
        segs = _Segments(inst)
        vals = segs.sorted_values(rel)  # fp32 sums, also under bf16 autocast
        diff = F.smooth_l1_loss(vals[1:], vals[:-1], reduction="none", beta=1.0).mean(dim=1)
        diff = torch.where(segs.same, diff, diff.new_zeros(()))
        pair_seg = segs.seg[1:]
        m = vals.shape[0]
        total = vals.new_zeros(m).index_add_(0, pair_seg, diff)
        npairs = vals.new_zeros(m).index_add_(0, pair_seg, segs.same.to(vals.dtype))
        per_seg = total / npairs.clamp(min=1.0)
        if self.pairs:
            counted = segs.both_clips()
            nxt = torch.cat([per_seg[1:], per_seg.new_zeros(1)])
            per_inst = per_seg + nxt
        else:
            counted = segs.count > 0
            per_inst = per_seg
        n = counted.sum().to(vals.dtype)
        return torch.where(counted, per_inst, per_inst.new_zeros(())).sum() / n.clamp(min=1.0)


class ForegroundTemporalLoss(LossTerm):
    """L_ft (beta = 2.5): an instance's mean motion should agree between the two clips.

    Per instance present in both clips of a train pair: the mean relative offset over its cells
    in each clip ``[S, 2]``, and the smooth L1 (beta 1) between the two means averaged over the
    steps and coordinates; then averaged over those instances (0 when there is none).
    """

    needs_pair = True

    def __init__(
        self, weight: float = 2.5, name: str = "fg_temporal", task: str | None = None
    ) -> None:
        super().__init__(name, weight, task)

    def forward(self, outputs: MotionNetOutput, batch: dict[str, Any]) -> torch.Tensor:
        rel, inst = _stack_clips(self, outputs, batch, pairs=True)
        segs = _Segments(inst)
        vals = segs.sorted_values(rel)  # fp32 sums, also under bf16 autocast
        m, k = vals.shape
        inst_sorted = inst.permute(1, 0, 2, 3).reshape(-1)[segs.order] > 0
        vals = torch.where(inst_sorted[:, None], vals, vals.new_zeros(()))
        sums = vals.new_zeros(m, k).index_add_(0, segs.seg, vals)
        means = sums / segs.count.clamp(min=1)[:, None].to(vals.dtype)
        counted = segs.both_clips()
        nxt = torch.cat([means[1:], means.new_zeros(1, k)])[:m]  # segment s + 1 (m may be 0)
        per_inst = F.smooth_l1_loss(means, nxt, reduction="none", beta=1.0).mean(dim=1)
        n = counted.sum().to(vals.dtype)
        return torch.where(counted, per_inst, per_inst.new_zeros(())).sum() / n.clamp(min=1.0)


WARPS = ("rigid", "release")
# The release's image origin: the pixel whose centre is its metric origin (120 - 0.5: its
# 2 / size normalisation puts pixel q at q + 0.5 under align_corners=False).
RELEASE_CENTRE_PX = 119.5


def release_warp(
    field: torch.Tensor,
    cls: torch.Tensor,
    pose1: torch.Tensor,
    pose2: torch.Tensor,
    grid: Grid,
    mode: str = "bilinear",
) -> tuple[torch.Tensor, torch.Tensor]:
    """Clip 1's field and class map carried into clip 2 as the authors' release does.

    The release draws the BEV as an image whose columns are x (axis H) and whose rows are y
    reversed (row ``r`` = cell ``W - 1 - r``), with pixel ``q`` at metric position
    ``s * (q - 119.5)`` (``s`` the cell size), and takes ``M = pose2^-1 pose1`` (clip 1 ->
    clip 2) with its 2x2 block ``R`` and translation ``t`` in those image coordinates:

    - field ``[B, S, 2, H, W]``: each output pixel ``g`` samples clip 1 at ``g + t`` (``mode``,
      zeros outside, pixel centres as ``align_corners=False``) and its vectors ``v`` become
      ``R^T v``;
    - class map ``cls [B, H, W]``: each output pixel samples clip 1 at ``R g + t`` by the
      nearest pixel (ties to even), zeros outside.

    Returns the warped ``[B, S, 2, H, W]`` field and ``[B, H, W]`` class map.
    """
    b, s, _, h, w = field.shape
    m = torch.linalg.solve(pose2.to(torch.float64), pose1.to(torch.float64))  # clip 1 -> 2
    rot, t = m[:, :2, :2], m[:, :2, 3]
    sx, sy = grid.voxel_size[0], grid.voxel_size[1]
    dev = field.device
    i = torch.arange(h, dtype=torch.float64, device=dev)[:, None].expand(h, w)
    j = torch.arange(w, dtype=torch.float64, device=dev)[None, :].expand(h, w)
    col, row = i, (w - 1) - j  # image pixel indices of each cell

    # Field: translation only, in image pixels; back to our (i, j): j = W - 1 - row.
    col_in = col[None] + t[:, 0, None, None] / sx
    row_in = row[None] + t[:, 1, None, None] / sy
    u = (2.0 * col_in + 1.0) / h - 1.0  # along H
    v = (2.0 * ((w - 1) - row_in) + 1.0) / w - 1.0  # along W
    sample = torch.stack([v, u], dim=-1).to(field.dtype)
    moved = F.grid_sample(
        field.reshape(b, s * 2, h, w), sample, mode=mode, padding_mode="zeros", align_corners=False
    ).view(b, s, 2, h, w)
    moved = torch.einsum("bji,bsjhw->bsihw", rot.to(field.dtype), moved)  # v @ R = R^T v

    # Class map: rotation and translation about the image's metric origin.
    gx = sx * (col - RELEASE_CENTRE_PX)
    gy = sy * (row - RELEASE_CENTRE_PX)
    g = torch.stack([gx, gy], dim=-1)  # [H, W, 2]
    g_in = torch.einsum("bij,hwj->bhwi", rot, g) + t[:, None, None, :]
    col_n = torch.round(g_in[..., 0] / sx + RELEASE_CENTRE_PX).long()
    row_n = torch.round(g_in[..., 1] / sy + RELEASE_CENTRE_PX).long()
    inside = (col_n >= 0) & (col_n < h) & (row_n >= 0) & (row_n < w)
    i_n = col_n.clamp(0, h - 1)
    j_n = ((w - 1) - row_n).clamp(0, w - 1)
    picked = torch.gather(cls.reshape(b, -1), 1, (i_n * w + j_n).reshape(b, -1)).view(b, h, w)
    return moved, torch.where(inside, picked, picked.new_zeros(()))


def _one_hot_class(cat: torch.Tensor, non_empty: torch.Tensor) -> torch.Tensor:
    """[B, H, W] float: 1 + class index of non-empty cells with a one-hot target, else 0."""
    top, idx = cat.max(dim=1)
    keep = non_empty.bool() & (top == 1.0)
    return torch.where(keep, idx + 1, torch.zeros_like(idx)).to(cat.dtype)


class BackgroundTemporalLoss(LossTerm):
    """L_bt (gamma = 0.1): the predicted field should agree with itself across the ego motion.

    The second clip of a pair is 0.05 s later: clip 1's cumulative displacement from its second
    offset on (``cumsum(rel1[:, 1:])``) and clip 2's from its first (``cumsum(rel2[:, :-1])``)
    cover the same 19 intervals. Clip 1's field is warped into clip 2's sensor frame with the
    rigid motion between the two poses (``sensor_to_global``): each clip-2 cell centre is
    mapped into clip 1's frame, clip 1's field sampled there (``mode`` "bilinear" or
    "nearest", zeros outside the grid) and its vectors rotated into clip 2's frame (yaw, the
    motion lives on the ground plane). Clip 1's one-hot class map is warped the same way by
    nearest sampling. Compared: the cells non-empty in clip 2 whose one-hot class equals the
    warped one (soft-labelled cells are left out). Value: the smooth L1 (beta 1), summed over
    the two coordinates, averaged over those cells and the 19 steps, pooled over the batch
    (0 when there is no such cell).

    ``grid`` (a ``Grid`` or its fields; config: ``${data.grid}``) gives the cell size and the
    crop, to turn cell indices into metres.

    ``warp="release"`` reproduces the authors' release instead (``release_warp``), which
    differs from the rigid warp above in four ways: it places the samples with the forward
    transform clip 1 -> clip 2 instead of its inverse, so its x translation has the opposite
    sign (y, flipped in its image layout, comes out right); it ignores the rotation when placing
    the field's samples; it rotates the vectors by the transpose of that rotation; and it
    warps the class map (with the rotation) about the pixel 119.5 of its image, 2 m off the
    grid's centre on the 256 x 256 grid. Its mask also keeps the non-empty clip-2 cells with a
    soft label where the warped clip-1 map is 0 (no one-hot class) too.
    """

    needs_pair = True

    def __init__(
        self,
        grid: Grid | Mapping[str, Any] | None = None,
        weight: float = 0.1,
        mode: str = "bilinear",
        name: str = "bg_temporal",
        task: str | None = None,
        warp: str = "rigid",
    ) -> None:
        super().__init__(name, weight, task)
        if mode not in ("bilinear", "nearest"):
            raise ValueError(
                f"loss term {name!r}: mode must be 'bilinear' or 'nearest', got {mode!r}"
            )
        if warp not in WARPS:
            raise ValueError(f"loss term {name!r}: warp must be one of {WARPS}, got {warp!r}")
        self.mode = mode
        self.warp = warp
        if grid is None:
            grid = Grid()
        elif not isinstance(grid, Grid):
            grid = Grid(**{k: v for k, v in dict(grid).items() if k != "_target_"})
        self.grid = grid

    def _sampling_grid(
        self, pose1: torch.Tensor, pose2: torch.Tensor, h: int, w: int, dtype: torch.dtype
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``grid_sample`` grid [B, H, W, 2] into clip 1 and the 2x2 rotation clip 1 -> clip 2."""
        g = self.grid
        if (g.H, g.W) != (h, w):
            raise ValueError(
                f"loss term {self.name!r}: predictions are {h} x {w} cells but the grid "
                f"{g.to_dict()} has {g.H} x {g.W}"
            )
        pose1 = pose1.to(torch.float64)
        pose2 = pose2.to(torch.float64)
        one_from_two = torch.linalg.solve(pose1, pose2)  # clip-2 sensor -> clip-1 sensor
        centres_x, centres_y = g.cell_centres()
        xs = torch.as_tensor(centres_x, dtype=torch.float64, device=pose1.device)
        ys = torch.as_tensor(centres_y, dtype=torch.float64, device=pose1.device)
        px, py = torch.meshgrid(xs, ys, indexing="ij")  # [H, W] metres, clip 2's frame
        rot = one_from_two[:, :2, :2]
        trans = one_from_two[:, :2, 3]
        pts = torch.stack([px, py], dim=-1)  # [H, W, 2]
        p1 = torch.einsum("bij,hwj->bhwi", rot, pts) + trans[:, None, None, :]
        sx, sy = g.voxel_size[0], g.voxel_size[1]
        ox = float(centres_x[0]) - 0.5 * sx  # lower edge of the grid along x, metres
        oy = float(centres_y[0]) - 0.5 * sy
        # align_corners=False: -1 and 1 are the outer edges of the first and last cell.
        u = 2.0 * (p1[..., 0] - ox) / (sx * h) - 1.0  # along H
        v = 2.0 * (p1[..., 1] - oy) / (sy * w) - 1.0  # along W
        sample = torch.stack([v, u], dim=-1).to(dtype)  # grid_sample: (x = W, y = H)
        two_from_one = rot.transpose(1, 2).to(dtype)  # R^-1 of a rotation is R^T
        return sample, two_from_one

    def forward(self, outputs: MotionNetOutput, batch: dict[str, Any]) -> torch.Tensor:
        pair, pair_out = _pair_of(self, batch)
        rel1 = outputs.relative_disp()
        rel2 = pair_out.relative_disp()
        b, s, _, h, w = rel1.shape
        check_shape(self.name, "batch['pair']['outputs'].disp", rel2, (b, s, 2, h, w))
        for key in ("sensor_to_global",):
            check_shape(self.name, f"batch[{key!r}]", batch[key], (b, 4, 4))
            check_shape(self.name, f"batch['pair'][{key!r}]", pair[key], (b, 4, 4))
        cum1 = cumsum_steps(rel1[:, 1:])  # [B, S-1, 2, H, W]
        cum2 = cumsum_steps(rel2[:, :-1])
        cls1 = _one_hot_class(batch["cat"].to(rel1.dtype), batch["non_empty"])
        cls2 = _one_hot_class(pair["cat"].to(rel1.dtype), pair["non_empty"])
        if self.warp == "release":
            warped, cls1_warped = release_warp(
                cum1,
                cls1,
                batch["sensor_to_global"],
                pair["sensor_to_global"],
                self.grid,
                self.mode,
            )
            mask = pair["non_empty"].bool() & (cls1_warped == cls2)
        else:
            sample, rot = self._sampling_grid(
                batch["sensor_to_global"], pair["sensor_to_global"], h, w, rel1.dtype
            )
            warped = F.grid_sample(
                cum1.reshape(b, (s - 1) * 2, h, w),
                sample,
                mode=self.mode,
                padding_mode="zeros",
                align_corners=False,
            ).view(b, s - 1, 2, h, w)
            warped = torch.einsum("bij,bsjhw->bsihw", rot, warped)
            cls1_warped = F.grid_sample(
                cls1[:, None], sample, mode="nearest", padding_mode="zeros", align_corners=False
            )[:, 0]
            mask = (cls2 > 0) & (cls1_warped == cls2)
        err = F.smooth_l1_loss(warped, cum2, reduction="none", beta=1.0).sum(dim=2)
        total = torch.where(mask[:, None], err, err.new_zeros(())).sum()
        n = mask.sum().to(err.dtype) * (s - 1)
        return total / n.clamp(min=1.0)
