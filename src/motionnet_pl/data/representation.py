"""Input representations (the paper's Table 4): BEV occupancy at any voxel scale, and the raw
points that the voxel (VoxelNet-style) and pillar (PointPillars-style) encoders read.

The target grid (``Grid``, SPEC section 1) never changes; the *input grid* has the same crop and
voxel size ``grid.voxel_size * input_voxel_scale``. The network maps the input grid onto the
target grid (``models.backbones.encoders.InputAdapter``): a finer x/y input by space-to-depth
(the paper: "reshape the subdivided voxels into a binary vector for each dx x dy region"), a
coarser one by nearest upsampling; the x/y ratio must therefore be an integer or its inverse.

Points in the cache are quantised: x, y, z to uint16 steps over the crop (64 m / 65535 ~ 1 mm
at the default crop), intensity to float16.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from motionnet_pl.data.grid import Grid

REPRESENTATIONS = ("bev", "voxel", "pillar")
POINT_REPRESENTATIONS = ("voxel", "pillar")
POINT_FEATURES = 5  # x, y, z (metres, current sensor frame), intensity, 1 = point / 0 = padding
_Q = 65535.0


def check_representation(representation: str) -> str:
    if representation not in REPRESENTATIONS:
        raise ValueError(f"representation must be one of {REPRESENTATIONS}, got {representation!r}")
    return representation


def input_grid(grid: Grid, input_voxel_scale: Sequence[float] = (1.0, 1.0, 1.0)) -> Grid:
    """The grid of the network input: ``grid``'s crop, voxel ``grid.voxel_size * scale``.

    Raises ``ValueError`` when the x/y cell counts of the two grids are not integer multiples of
    each other (no adapter could map one onto the other).
    """
    scale = tuple(float(s) for s in input_voxel_scale)
    if len(scale) != 3 or min(scale) <= 0:
        raise ValueError(f"input_voxel_scale must be 3 positive factors, got {input_voxel_scale}")
    if scale == (1.0, 1.0, 1.0):
        return grid
    voxel = tuple(v * s for v, s in zip(grid.voxel_size, scale, strict=True))
    out = Grid(grid.x_range, grid.y_range, grid.z_range, voxel)
    xy_factor(grid, out)
    return out


def xy_factor(grid: Grid, in_grid: Grid) -> tuple[int, int]:
    """(down, up): the input grid has ``down`` times more x/y cells than ``grid`` (space-to-depth
    by ``down``), or ``up`` times fewer (nearest upsampling by ``up``); one of them is 1."""
    for a, b in ((in_grid.H, grid.H), (in_grid.W, grid.W)):
        if not (a % b == 0 or b % a == 0):
            raise ValueError(
                f"input grid {in_grid.H} x {in_grid.W} cells cannot be mapped onto the target grid "
                f"{grid.H} x {grid.W}: the x/y cell counts must be integer multiples of each other"
            )
    if in_grid.H // grid.H != in_grid.W // grid.W or grid.H // in_grid.H != grid.W // in_grid.W:
        raise ValueError(
            f"input grid {in_grid.H} x {in_grid.W} must scale x and y alike onto "
            f"{grid.H} x {grid.W}"
        )
    if in_grid.H >= grid.H:
        return in_grid.H // grid.H, 1
    return 1, grid.H // in_grid.H


def quantise_points(points: np.ndarray, grid: Grid) -> tuple[np.ndarray, np.ndarray]:
    """Points ``[N, >=4]`` inside the crop -> (xyz uint16 [N, 3], intensity float16 [N])."""
    lo, hi = grid.lower, grid.upper
    q = np.rint((np.asarray(points[:, :3], np.float64) - lo) / (hi - lo) * _Q)
    return np.clip(q, 0, _Q).astype(np.uint16), np.asarray(points[:, 3]).astype(np.float16)


def dequantise_points(xyz: np.ndarray, intensity: np.ndarray, grid: Grid) -> np.ndarray:
    """Inverse of ``quantise_points``: float32 ``[N, 4]`` (x, y, z metres, intensity)."""
    lo, hi = grid.lower, grid.upper
    p = xyz.astype(np.float64) / _Q * (hi - lo) + lo
    return np.concatenate([p, intensity.astype(np.float64)[:, None]], axis=1).astype(np.float32)


def cap_points(points: np.ndarray, max_points: int) -> np.ndarray:
    """At most ``max_points`` rows of ``points``, evenly spaced in input order (deterministic);
    ``max_points <= 0`` keeps all."""
    if max_points <= 0 or len(points) <= max_points:
        return points
    keep = np.linspace(0, len(points) - 1, max_points).round().astype(np.int64)
    return points[keep]


def point_tensor(xyz: np.ndarray, intensity: np.ndarray, counts: np.ndarray, grid: Grid):
    """Cache point arrays -> float32 ``[T, P, 5]`` (x, y, z, intensity, valid), ``P`` = the most
    points of any frame; frame ``t`` holds ``counts[t]`` points, then zero padding."""
    counts = np.asarray(counts, dtype=np.int64)
    t, p = len(counts), int(counts.max()) if len(counts) else 0
    out = np.zeros((t, p, POINT_FEATURES), dtype=np.float32)
    frame = np.repeat(np.arange(t), counts)
    slot = np.arange(len(frame)) - np.repeat(np.cumsum(counts) - counts, counts)
    out[frame, slot, :4] = dequantise_points(xyz, intensity, grid)
    out[frame, slot, 4] = 1.0
    return out
