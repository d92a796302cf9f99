"""Voxelisation of one sweep into the BEV occupancy grid (SPEC section 1)."""

from __future__ import annotations

import numpy as np

from motionnet_pl.data.grid import Grid


def occupancy(points: np.ndarray, grid: Grid = Grid()) -> np.ndarray:  # noqa: B008 - frozen
    """bool [Z, H, W]: voxels holding at least one point (axis H is x, axis W is y).

    ``points`` is [N, >=3] (x, y, z in metres, extra columns ignored), in the sensor frame of the
    sweep the grid is centred on. Points outside the crop (strict bounds) are dropped; the cell
    index is ``Grid.cell_index``.
    """
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] < 3:
        raise ValueError(f"occupancy: points must be [N, >=3], got shape {points.shape}")
    if not np.issubdtype(points.dtype, np.number):
        raise ValueError(f"occupancy: points must be numeric, got dtype {points.dtype}")
    idx, mask = grid.cell_index(points)
    idx = idx[mask]
    occ = np.zeros((grid.Z, grid.H, grid.W), dtype=bool)
    occ[idx[:, 2], idx[:, 0], idx[:, 1]] = True
    return occ
