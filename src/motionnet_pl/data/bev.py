"""Voxelisation of sweeps into the BEV occupancy grid (SPEC section 1): the one voxeliser, used by
the preprocessing (``occupancy``, per frame ``[Z, H, W]``) and the streaming predictor
(``voxel_cells`` / ``fill_voxels``, the frames ``[T, H, W, Z]`` with the height axis last).

Both go through ``voxel_cells``, so both paths give the same voxels: the cell index is
``Grid.axis_index`` (float64, strict crop), one coordinate column at a time.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from motionnet_pl.data.grid import Grid

# Half side, metres, of the square around the sensor whose points are dropped (|x| and |y|
# below it: the ego car's own returns, SPEC section 1).
EGO_SQUARE = 1.0


def voxel_cells(
    frames: Sequence[np.ndarray],
    grid: Grid,
    remove_close: float | None = None,
    transforms: Sequence[np.ndarray | None] | None = None,
    planar: bool = False,
) -> list[np.ndarray]:
    """Per frame ``t``, int64 flat indices into ``[T, H, W, Z]`` of its occupied voxels (with
    repeats, one per point kept); with ``planar``, into ``[T, Z, H, W]`` (the model input's
    own order, for runtimes that take it contiguous).

    ``frames``: points ``[N_t, >=3]`` (x, y, z metres; extra columns ignored). ``transforms``:
    per frame a 4x4 matrix (or None) moving its points into the grid's frame first (ego
    compensation), as ``geometry.transform_points`` (float64, the result rounded to the points'
    float32). ``remove_close``: then drop the points with |x| < r and |y| < r (the ego square,
    ``EGO_SQUARE``), as ``nuscenes.drop_close``. Points outside the crop are dropped.
    Frame by frame and one coordinate column at a time: a frame's columns stay in cache.
    """
    if not frames:
        raise ValueError("voxelise_frames: need at least one frame")
    transforms = list(transforms) if transforms is not None else [None] * len(frames)
    if len(transforms) != len(frames):
        raise ValueError(f"voxelise_frames: {len(transforms)} transforms for {len(frames)} frames")
    shape = grid.shape_xyz
    cells = []
    for t, (pts, m) in enumerate(zip(frames, transforms, strict=True)):
        if pts.ndim != 2 or pts.shape[1] < 3:
            raise ValueError(f"voxelise_frames: frame {t} must be [N, >=3], got {pts.shape}")
        cols = [pts[:, a] for a in range(3)]
        if m is not None:  # as transform_points: float64, rounded to the points' float32
            src = [c.astype(np.float64) for c in cols]
            out = np.float32 if pts.dtype == np.float32 else np.float64
            moved = []
            for a in range(3):  # ((m0 x + m1 y) + m2 z) + m3, added in place
                acc = src[0] * m[a, 0]
                acc += m[a, 1] * src[1]
                acc += m[a, 2] * src[2]
                acc += m[a, 3]
                moved.append(acc.astype(out))
            cols = moved
        keep = np.ones(len(pts), dtype=bool)
        if remove_close:
            keep &= ~((np.abs(cols[0]) < remove_close) & (np.abs(cols[1]) < remove_close))
        flat = None  # ((t * n0 + i0) * n1 + i1) * n2 + i2, in place
        for axis in (2, 0, 1) if planar else (0, 1, 2):
            i, inside = grid.axis_index(axis, cols[axis])
            keep &= inside
            if flat is None:
                flat = i
                flat += t * shape[axis]
            else:
                flat *= shape[axis]
                flat += i
        cells.append(flat[keep])
    return cells


def fill_voxels(cells: Sequence[np.ndarray], grid: Grid, planar: bool = False) -> np.ndarray:
    """uint8 ``[T, H, W, Z]`` (T = ``len(cells)``) with 1 at the flat indices of ``cells``;
    ``[T, Z, H, W]`` with ``planar`` (cells from ``voxel_cells(..., planar=True)``)."""
    height, width, depth = grid.shape_xyz
    shape = (depth, height, width) if planar else (height, width, depth)
    occ = np.zeros((len(cells), *shape), dtype=np.uint8)
    occ.reshape(-1)[np.concatenate(cells)] = 1
    return occ


def voxelise_frames(
    frames: Sequence[np.ndarray],
    grid: Grid,
    remove_close: float | None = None,
    transforms: Sequence[np.ndarray | None] | None = None,
    planar: bool = False,
) -> np.ndarray:
    """uint8 ``[T, H, W, Z]``: 1 in the voxels holding a point of frame ``t`` (``voxel_cells``),
    i.e. ``occupancy`` of every frame with the height axis last (the channels-last memory of
    the model input); ``[T, Z, H, W]`` with ``planar``."""
    cells = voxel_cells(frames, grid, remove_close, transforms, planar=planar)
    return fill_voxels(cells, grid, planar=planar)


def occupancy(points: np.ndarray, grid: Grid = Grid()) -> np.ndarray:  # noqa: B008 - frozen
    """bool [Z, H, W]: voxels holding at least one point (axis H is x, axis W is y).

    ``points`` is [N, >=3] (x, y, z in metres, extra columns ignored), in the sensor frame of the
    sweep the grid is centred on. Points outside the crop (strict bounds) are dropped; the cell
    index is ``Grid.cell_index`` (through ``voxel_cells``).
    """
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] < 3:
        raise ValueError(f"occupancy: points must be [N, >=3], got shape {points.shape}")
    if not np.issubdtype(points.dtype, np.number):
        raise ValueError(f"occupancy: points must be numeric, got dtype {points.dtype}")
    flat = voxel_cells([points], grid)[0]  # into [H, W, Z]: (i * W + j) * Z + k
    depth, plane = grid.Z, grid.H * grid.W
    occ = np.zeros((grid.Z, grid.H, grid.W), dtype=bool)
    occ.reshape(-1)[(flat % depth) * plane + flat // depth] = True
    return occ
