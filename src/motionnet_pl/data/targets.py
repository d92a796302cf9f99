"""Ground-truth targets of one clip from the current sweep and the boxes (SPEC section 2).

Two forms: the sparse form of the cache (one row per non-empty cell, ARCHITECTURE.md "Clips and
the cache") from ``compute_sparse_targets``, and the dense form of SPEC section 6 (without the
batch axis) from ``densify_targets``; ``compute_targets`` is the composition of the two.

Boxes are ``[K, S, 10]`` (centre xyz, size wlh, quaternion wxyz, metres), step 0 = now and
steps 1..S-1 the future sweeps; a row of NaN means that instance has no box at that step. The
instance id of a point is its box index k + 1 (0 = no box).

Choices the SPEC leaves open:
- Displacement of an invalid (cell, step) entry is stored as 0, whatever its points say.
- Motion state uses the stored displacement, so invalid steps count as 0 displacement, and the
  comparison ``norm <= 0.01 m`` allows ``STATIC_TOLERANCE_M`` of float rounding (a box moving
  exactly 0.01 m is static).
"""

from __future__ import annotations

import numpy as np

from motionnet_pl.data.classes import NUM_CLASSES
from motionnet_pl.data.geometry import points_in_box, quat_conj, quat_mul, quat_to_rot
from motionnet_pl.data.grid import Grid

# SPEC section 2: 0.2 m/s x 0.05 s.
STATIC_THRESHOLD_M = 0.01
STATIC_TOLERANCE_M = 1e-6
# Cell category: one-hot when the top share >= 4/5, displacement when >= 1/2 (as fractions, so
# that shares compare exactly in integers).
_ONE_HOT_SHARE = (4, 5)
_MOTION_SHARE = (1, 2)
# Slack on the axis-aligned pre-filter only; the exact test is geometry.points_in_box.
_AABB_MARGIN_M = 1e-6

SPARSE_KEYS = ("cells", "cat", "instance", "state", "disp", "valid")


def _check_points(points: np.ndarray, name: str = "points") -> np.ndarray:
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] < 3:
        raise ValueError(f"{name} must be [N, >=3], got shape {points.shape}")
    if not np.issubdtype(points.dtype, np.number):
        raise ValueError(f"{name} must be numeric, got dtype {points.dtype}")
    return points


def _check_boxes(boxes: np.ndarray, future_steps: int | None) -> tuple[np.ndarray, np.ndarray]:
    """float64 boxes [K, S, 10] and bool has_box [K, S] (row fully finite)."""
    boxes = np.asarray(boxes, dtype=np.float64)
    if boxes.ndim != 3 or boxes.shape[2] != 10 or boxes.shape[1] < 2:
        raise ValueError(
            f"boxes must be [K, S, 10] with S >= 2 (now + future steps), got shape {boxes.shape}"
        )
    if future_steps is not None and boxes.shape[1] != future_steps + 1:
        raise ValueError(
            f"boxes have {boxes.shape[1]} steps, expected future_steps + 1 = {future_steps + 1}"
        )
    nan = np.isnan(boxes)
    has_box = ~nan.any(axis=2)
    partial = nan.any(axis=2) & ~nan.all(axis=2)
    if partial.any():
        k, s = np.argwhere(partial)[0]
        raise ValueError(f"boxes[{k}, {s}] is partly NaN: a row is either a box or all NaN")
    rows = boxes[has_box]
    if not np.isfinite(rows).all():
        k, s = np.argwhere(has_box & ~np.isfinite(boxes).all(axis=2))[0]
        raise ValueError(f"boxes[{k}, {s}] has an infinite value")
    bad_size = has_box & (boxes[..., 3:6] < 0).any(axis=2)
    if bad_size.any():
        k, s = np.argwhere(bad_size)[0]
        raise ValueError(f"boxes[{k}, {s}] has a negative size {boxes[k, s, 3:6]}")
    bad_quat = has_box & (np.linalg.norm(boxes[..., 6:10], axis=2) < 1e-9)
    if bad_quat.any():
        k, s = np.argwhere(bad_quat)[0]
        raise ValueError(f"boxes[{k}, {s}] has a zero quaternion")
    return boxes, has_box


def _check_categories(categories: np.ndarray, num_boxes: int) -> np.ndarray:
    categories = np.asarray(categories)
    if categories.shape != (num_boxes,):
        raise ValueError(f"categories must be [K] = [{num_boxes}], got shape {categories.shape}")
    if num_boxes and not np.issubdtype(categories.dtype, np.integer):
        raise ValueError(f"categories must be integers, got dtype {categories.dtype}")
    if num_boxes and (categories.min() < 1 or categories.max() >= NUM_CLASSES):
        raise ValueError(f"categories must be in 1..{NUM_CLASSES - 1}, got {np.unique(categories)}")
    return categories.astype(np.int64)


def _box_membership(p: np.ndarray, boxes_now: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every (box, point) pair with the point inside the box, sorted by point then box.

    ``p`` is float64 [N, 3], ``boxes_now`` [K, 10] (NaN rows = no box). Returns int64 box index
    [M] and point index [M].
    """
    k_all = np.flatnonzero(~np.isnan(boxes_now).any(axis=1))
    empty = np.zeros(0, dtype=np.int64)
    if k_all.size == 0 or p.shape[0] == 0:
        return empty, empty
    # Axis-aligned half extents of each rotated box, to cut the candidates before the exact test.
    rot = quat_to_rot(boxes_now[k_all, 6:10])
    half = boxes_now[k_all][:, [4, 3, 5]] / 2  # length along box x, width along y, height z
    aabb = np.einsum("kij,kj->ki", np.abs(rot), half) + _AABB_MARGIN_M
    centre = boxes_now[k_all, :3]
    x_order = np.argsort(p[:, 0], kind="stable")
    xs = p[x_order, 0]
    lo = np.searchsorted(xs, centre[:, 0] - aabb[:, 0], side="left")
    hi = np.searchsorted(xs, centre[:, 0] + aabb[:, 0], side="right")
    box_idx, point_idx = [], []
    for n, k in enumerate(k_all):  # K ~ 35 boxes, each step vectorised over its candidates
        cand = x_order[lo[n] : hi[n]]
        near = np.all(np.abs(p[cand, 1:3] - centre[n, 1:3]) <= aabb[n, 1:3], axis=1)
        cand = cand[near]
        inside = cand[points_in_box(p[cand], boxes_now[k])]
        point_idx.append(inside)
        box_idx.append(np.full(inside.size, k, dtype=np.int64))
    box_idx = np.concatenate(box_idx)
    point_idx = np.concatenate(point_idx)
    order = np.lexsort((box_idx, point_idx))
    return box_idx[order], point_idx[order]


def _labels_from_membership(
    n: int, box_idx: np.ndarray, point_idx: np.ndarray, categories: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Class [N] and instance id [N] (int64): the last box containing each point wins."""
    instance = np.zeros(n, dtype=np.int64)
    if point_idx.size:
        # Pairs are sorted by point then box: the last pair of a point is its highest box.
        last = np.r_[point_idx[1:] != point_idx[:-1], True]
        instance[point_idx[last]] = box_idx[last] + 1
    cls = np.zeros(n, dtype=np.int64)
    fg = instance > 0
    cls[fg] = categories[instance[fg] - 1]
    return cls, instance


def point_labels(
    points: np.ndarray, boxes_now: np.ndarray, categories: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Class (0..4) and instance id (box index + 1, 0 = none) of each point, int64 [N] each.

    ``points`` [N, >=3] metres (no crop applied), ``boxes_now`` [K, 10] (NaN rows = no box),
    ``categories`` [K] in 1..4. Inside = box frame, all axes, bounds inclusive; later boxes
    overwrite earlier ones.
    """
    p = _check_points(points).astype(np.float64)[:, :3]
    boxes_now = np.asarray(boxes_now, dtype=np.float64)
    if boxes_now.ndim != 2 or boxes_now.shape[1] != 10:
        raise ValueError(f"boxes_now must be [K, 10], got shape {boxes_now.shape}")
    categories = _check_categories(categories, boxes_now.shape[0])
    box_idx, point_idx = _box_membership(p, boxes_now)
    return _labels_from_membership(p.shape[0], box_idx, point_idx, categories)


def _box_motion(
    boxes: np.ndarray, has_box: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rigid motion of each box from now to each future step.

    Returns rotation [K, F, 3, 3], translation [K, F, 3] with ``p_s = R p + t`` (R = rot(q0^-1 *
    q1), t = c1 - R c0), and bool [K, F]: the box exists now and at that step (F = S - 1).
    """
    known = has_box[:, :1] & has_box[:, 1:]
    safe = np.where(known[..., None], boxes[:, 1:], 0.0)
    safe[..., 6] = np.where(known, safe[..., 6], 1.0)  # identity quaternion where unknown
    now = np.where(has_box[:, :1, None], boxes[:, :1], 0.0)
    now[..., 6] = np.where(has_box[:, :1], now[..., 6], 1.0)
    q_rel = quat_mul(
        quat_conj(np.broadcast_to(now[..., 6:10], safe[..., 6:10].shape)), safe[..., 6:10]
    )
    rot = quat_to_rot(q_rel)
    trans = safe[..., :3] - np.einsum("kfij,kj->kfi", rot, now[:, 0, :3])
    return rot, trans, known


def _inbox_displacement(
    p: np.ndarray,
    boxes: np.ndarray,
    has_box: np.ndarray,
    box_idx: np.ndarray,
    point_idx: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Displacement of the points inside at least one box now.

    Returns their point indices [G] (ascending), xy displacement float64 [G, F, 2] and bool
    [G, F]: at each step the last of the point's boxes with a box at that step moves it; with
    none the point has no displacement (False, displacement 0).
    """
    f = boxes.shape[1] - 1
    if point_idx.size == 0:
        return point_idx, np.zeros((0, f, 2)), np.zeros((0, f), dtype=bool)
    rot, trans, known = _box_motion(boxes, has_box)
    starts = np.flatnonzero(np.r_[True, point_idx[1:] != point_idx[:-1]])
    points_g = point_idx[starts]
    # Pairs are sorted by point then box, so the highest pair index with a known box at step s,
    # within a point's run, is that point's winning box at s.
    pair = np.where(known[box_idx], np.arange(box_idx.size)[:, None], -1)
    winner = np.maximum.reduceat(pair, starts, axis=0)  # [G, F]
    valid = winner >= 0
    box_w = box_idx[np.maximum(winner, 0)]
    steps = np.arange(f)[None, :]
    pg = p[points_g]
    moved = np.einsum("gfij,gj->gfi", rot[box_w, steps, :2], pg) + trans[box_w, steps, :2]
    disp = np.where(valid[..., None], moved - pg[:, None, :2], 0.0)
    return points_g, disp, valid


def point_displacement(points: np.ndarray, boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """xy displacement float64 [N, S-1, 2] of each point to each future step, and bool [N, S-1].

    ``points`` [N, >=3] metres (no crop applied), ``boxes`` [K, S, 10]. Points in no box move 0
    (valid); a point whose boxes all lack an annotation at a step is invalid there (0 stored).
    """
    p = _check_points(points).astype(np.float64)[:, :3]
    boxes, has_box = _check_boxes(boxes, None)
    box_idx, point_idx = _box_membership(p, boxes[:, 0])
    points_g, disp_g, valid_g = _inbox_displacement(p, boxes, has_box, box_idx, point_idx)
    f = boxes.shape[1] - 1
    disp = np.zeros((p.shape[0], f, 2))
    valid = np.ones((p.shape[0], f), dtype=bool)
    disp[points_g] = disp_g
    valid[points_g] = valid_g
    return disp, valid


def compute_sparse_targets(
    points: np.ndarray,
    boxes: np.ndarray,
    categories: np.ndarray,
    grid: Grid = Grid(),  # noqa: B008 - frozen dataclass
    future_steps: int | None = None,
) -> dict[str, np.ndarray]:
    """Targets of the non-empty cells (the cache form, F = S - 1 future steps).

    ``points`` [N, >=3] current sweep in its own frame (metres; only the crop is applied),
    ``boxes`` [K, S, 10], ``categories`` [K] in 1..4; ``future_steps``, when given, must be S - 1.
    Returns ``cells`` int32 [C] (flat ``h * W + w``, ascending), ``cat`` float32 [C, 5],
    ``instance`` int32 [C], ``state`` uint8 [C] (0 static, 1 moving), ``disp`` float32
    [C, F, 2] (absolute, metres, channel 0 = x), ``valid`` bool [C, F].
    """
    points = _check_points(points)
    boxes, has_box = _check_boxes(boxes, future_steps)
    categories = _check_categories(categories, boxes.shape[0])
    f = boxes.shape[1] - 1

    idx, in_crop = grid.cell_index(points)
    p = points[in_crop, :3].astype(np.float64)
    n = p.shape[0]
    cell_of_point = idx[in_crop, 0] * grid.W + idx[in_crop, 1]

    box_idx, point_idx = _box_membership(p, boxes[:, 0])
    cls, instance = _labels_from_membership(n, box_idx, point_idx, categories)

    counts_all = np.bincount(cell_of_point, minlength=grid.H * grid.W)
    cells = np.flatnonzero(counts_all)
    c = cells.size
    lookup = np.zeros(grid.H * grid.W, dtype=np.int64)
    lookup[cells] = np.arange(c)
    row = lookup[cell_of_point]  # [N] row of each point's cell
    total = counts_all[cells]

    hist = np.bincount(row * NUM_CLASSES + cls, minlength=c * NUM_CLASSES).reshape(c, NUM_CLASSES)
    top = np.argmax(hist, axis=1)  # first maximum = lowest class index
    top_count = hist[np.arange(c), top]
    one_hot = top_count * _ONE_HOT_SHARE[1] >= total * _ONE_HOT_SHARE[0]
    moving_share = top_count * _MOTION_SHARE[1] >= total * _MOTION_SHARE[0]
    cat = hist / total[:, None]
    cat[one_hot] = np.eye(NUM_CLASSES)[top[one_hot]]

    # Cells whose top class is background: their top-class points are in no box, so they move 0
    # and are valid, and their instance is 0. Only foreground top classes need the in-box points.
    disp = np.zeros((c, f, 2))
    valid = np.repeat(moving_share[:, None], f, axis=1)
    cell_instance = np.zeros(c, dtype=np.int64)
    points_g, disp_g, valid_g = _inbox_displacement(p, boxes, has_box, box_idx, point_idx)
    row_g = row[points_g]
    top_g = cls[points_g] == top[row_g]  # in-box points of their cell's (foreground) top class
    sel = np.flatnonzero(top_g)
    if sel.size:
        order = sel[np.lexsort((points_g[sel], row_g[sel]))]  # by cell, then input order
        rows_sorted = row_g[order]
        starts = np.flatnonzero(np.r_[True, rows_sorted[1:] != rows_sorted[:-1]])
        fg_rows = rows_sorted[starts]
        first_point = points_g[order[starts]]
        cell_instance[fg_rows] = np.where(one_hot[fg_rows], instance[first_point], 0)
        sums = np.add.reduceat(disp_g[order], starts, axis=0)
        missing = np.add.reduceat((~valid_g[order]).astype(np.int64), starts, axis=0)
        use = moving_share[fg_rows]
        fg_rows, sums, missing = fg_rows[use], sums[use], missing[use]
        disp[fg_rows] = sums / top_count[fg_rows, None, None]
        valid[fg_rows] &= missing == 0
    disp[~valid] = 0.0

    norm = np.hypot(disp[..., 0], disp[..., 1])
    moving = np.any(norm > STATIC_THRESHOLD_M + STATIC_TOLERANCE_M, axis=1)
    return {
        "cells": cells.astype(np.int32),
        "cat": cat.astype(np.float32),
        "instance": cell_instance.astype(np.int32),
        "state": moving.astype(np.uint8),
        "disp": disp.astype(np.float32),
        "valid": valid,
    }


def densify_targets(
    sparse: dict[str, np.ndarray],
    grid: Grid = Grid(),  # noqa: B008 - frozen dataclass
) -> dict[str, np.ndarray]:
    """Dense targets of SPEC section 6 (no batch axis) from the sparse form.

    Returns ``disp`` float32 [F, 2, H, W], ``valid`` bool [F, H, W], ``cat`` float32 [5, H, W],
    ``non_empty`` bool [H, W], ``instance`` int64 [H, W], ``state`` int64 [H, W]; empty cells
    are zero, invalid and not non-empty.
    """
    missing = [k for k in SPARSE_KEYS if k not in sparse]
    if missing:
        raise ValueError(f"sparse targets lack keys {missing}; expected {list(SPARSE_KEYS)}")
    hw = grid.H * grid.W
    cells = np.asarray(sparse["cells"]).astype(np.int64)
    c = cells.size
    disp = np.asarray(sparse["disp"])
    if disp.ndim != 3 or disp.shape[0] != c or disp.shape[2] != 2:
        raise ValueError(f"sparse disp must be [C={c}, F, 2], got shape {disp.shape}")
    f = disp.shape[1]
    expected = {"cat": (c, NUM_CLASSES), "instance": (c,), "state": (c,), "valid": (c, f)}
    for key, shape in expected.items():
        if np.shape(sparse[key]) != shape:
            raise ValueError(
                f"sparse {key} must be {list(shape)}, got {list(np.shape(sparse[key]))}"
            )
    if c and (cells.min() < 0 or cells.max() >= hw):
        raise ValueError(
            f"sparse cells must be in [0, H*W = {hw}), got [{cells.min()}, {cells.max()}]"
        )

    out_disp = np.zeros((f, 2, hw), dtype=np.float32)
    out_disp[:, :, cells] = disp.transpose(1, 2, 0)
    out_valid = np.zeros((f, hw), dtype=bool)
    out_valid[:, cells] = np.asarray(sparse["valid"], dtype=bool).T
    out_cat = np.zeros((NUM_CLASSES, hw), dtype=np.float32)
    out_cat[:, cells] = np.asarray(sparse["cat"]).T
    non_empty = np.zeros(hw, dtype=bool)
    non_empty[cells] = True
    instance = np.zeros(hw, dtype=np.int64)
    instance[cells] = sparse["instance"]
    state = np.zeros(hw, dtype=np.int64)
    state[cells] = sparse["state"]
    h, w = grid.H, grid.W
    return {
        "disp": out_disp.reshape(f, 2, h, w),
        "valid": out_valid.reshape(f, h, w),
        "cat": out_cat.reshape(NUM_CLASSES, h, w),
        "non_empty": non_empty.reshape(h, w),
        "instance": instance.reshape(h, w),
        "state": state.reshape(h, w),
    }


def compute_targets(
    points: np.ndarray,
    boxes: np.ndarray,
    categories: np.ndarray,
    grid: Grid = Grid(),  # noqa: B008 - frozen dataclass
    future_steps: int | None = None,
) -> dict[str, np.ndarray]:
    """Dense targets of one clip (SPEC section 6 without the batch axis).

    Same arguments as ``compute_sparse_targets``; returns ``disp`` float32 [F, 2, H, W]
    (absolute displacement from now to each future step, metres, channel 0 = x), ``valid``
    bool [F, H, W], ``cat`` float32 [5, H, W], ``non_empty`` bool [H, W], ``instance`` int64
    [H, W] (box index + 1, 0 = none), ``state`` int64 [H, W] (0 static, 1 moving).
    """
    sparse = compute_sparse_targets(points, boxes, categories, grid, future_steps)
    return densify_targets(sparse, grid)
