"""The BEV grid: crop and voxel size (SPEC section 1)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def cell_count(lo: float, hi: float, size: float) -> int:
    """Cells of ``size`` metres over ``[lo, hi]``: ``ceil((hi - lo) / size)``, the quotient
    rounded to 6 decimals first so that 64 / 0.25 is 256, not 257 (SPEC section 1: the height
    axis has ceil(5 / 0.4) = 13 cells). The one home of this count (``Grid.shape_xyz``, the
    config's ``${grid_cells:...}`` resolver)."""
    return math.ceil(round((float(hi) - float(lo)) / float(size), 6))


@dataclass(frozen=True)
class Grid:
    """Crop (metres, sensor frame of the current sweep, strict bounds) and voxel size.

    Axis H is x, axis W is y, axis Z is z. Cell index along an axis is
    ``floor(c / size) - floor(lo / size)`` (the authors' convention).
    """

    x_range: tuple[float, float] = (-32.0, 32.0)
    y_range: tuple[float, float] = (-32.0, 32.0)
    z_range: tuple[float, float] = (-3.0, 2.0)
    voxel_size: tuple[float, float, float] = (0.25, 0.25, 0.4)

    def __post_init__(self) -> None:
        for name, (lo, hi) in zip("xyz", (self.x_range, self.y_range, self.z_range), strict=True):
            if not hi > lo:
                raise ValueError(f"grid.{name}_range must have max > min, got {(lo, hi)}")
        if len(self.voxel_size) != 3 or min(self.voxel_size) <= 0:
            raise ValueError(f"grid.voxel_size must be 3 positive sizes, got {self.voxel_size}")
        # A frozen dataclass from YAML lists: normalise to tuples so the grid is hashable.
        for f in ("x_range", "y_range", "z_range", "voxel_size"):
            object.__setattr__(self, f, tuple(float(v) for v in getattr(self, f)))

    @property
    def lower(self) -> np.ndarray:
        return np.array([self.x_range[0], self.y_range[0], self.z_range[0]])

    @property
    def upper(self) -> np.ndarray:
        return np.array([self.x_range[1], self.y_range[1], self.z_range[1]])

    @property
    def size(self) -> np.ndarray:
        return np.asarray(self.voxel_size, dtype=np.float64)

    @property
    def shape_xyz(self) -> tuple[int, int, int]:
        """Cells along x, y, z: (H, W, Z)."""
        ranges = (self.x_range, self.y_range, self.z_range)
        return tuple(
            cell_count(lo, hi, s) for (lo, hi), s in zip(ranges, self.voxel_size, strict=True)
        )  # type: ignore[return-value]

    @property
    def H(self) -> int:  # noqa: N802 - the layout's own letter
        return self.shape_xyz[0]

    @property
    def W(self) -> int:  # noqa: N802
        return self.shape_xyz[1]

    @property
    def Z(self) -> int:  # noqa: N802
        return self.shape_xyz[2]

    def crop_mask(self, points: np.ndarray) -> np.ndarray:
        """bool [N]: points strictly inside the crop (points [N, >=3])."""
        p = points[:, :3]
        return np.all((p > self.lower) & (p < self.upper), axis=1)

    def cell_index(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Integer (i, j, k) per point [N, 3] and the mask of points inside the crop and grid.

        Points outside the crop get an index too; callers keep ``mask`` rows only. One
        ``axis_index`` per coordinate column (faster than on the [N, 3] block).
        """
        p = np.asarray(points)[:, :3]
        idx = np.empty((len(p), 3), dtype=np.int64)
        mask = np.ones(len(p), dtype=bool)
        for axis in range(3):
            idx[:, axis], inside = self.axis_index(axis, p[:, axis])
            mask &= inside
        return idx, mask

    def axis_index(self, axis: int, coords: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Cell index along ``axis`` (0 x, 1 y, 2 z) of ``coords`` [N] and the mask of those
        strictly inside the crop and the grid: ``floor(c / size) - floor(lo / size)`` in
        float64 (the authors' convention)."""
        c = np.asarray(coords, dtype=np.float64)
        lo, hi = (self.x_range, self.y_range, self.z_range)[axis]
        size = self.voxel_size[axis]
        q = c / size
        np.floor(q, out=q)
        i = q.astype(np.int64)
        i -= math.floor(lo / size)
        inside = c > lo
        inside &= c < hi
        inside &= i.view(np.uint64) < self.shape_xyz[axis]  # 0 <= i < n: negatives wrap high
        return i, inside

    def cell_centres(self) -> tuple[np.ndarray, np.ndarray]:
        """Centre x of each H cell and centre y of each W cell, metres."""
        sx, sy, _ = self.voxel_size
        ox = math.floor(self.x_range[0] / sx) * sx
        oy = math.floor(self.y_range[0] / sy) * sy
        return ox + (np.arange(self.H) + 0.5) * sx, oy + (np.arange(self.W) + 0.5) * sy

    def to_dict(self) -> dict:
        return {
            "x_range": list(self.x_range),
            "y_range": list(self.y_range),
            "z_range": list(self.z_range),
            "voxel_size": list(self.voxel_size),
        }
