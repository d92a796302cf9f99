"""Occupancy grid: cell indices worked out by hand from SPEC section 1; the one voxeliser
(``voxel_cells``) gives the same voxels in both layouts (preprocessing, streaming)."""

import numpy as np
import pytest

from motionnet_pl.data.bev import occupancy, voxelise_frames
from motionnet_pl.data.geometry import transform_points
from motionnet_pl.data.grid import Grid, cell_count
from tests.helpers import random_points

# H = W = 8 / 0.25 = 32, Z = ceil(5 / 0.4) = 13.
# i = floor(x / 0.25) + 16, j = floor(y / 0.25) + 16,
# k = floor(z / 0.4) - floor(-7.5) = floor(z / 0.4) + 8
TINY = Grid(x_range=(-4.0, 4.0), y_range=(-4.0, 4.0), z_range=(-3.0, 2.0))


def test_hand_placed_points_land_in_their_voxels():
    points = np.array(
        [
            [0.1, 0.1, 0.1, 7.0, 1.0],  # i 16, j 16, k 8
            [0.2, 0.05, 0.3, 0.0, 0.0],  # same voxel again
            [-0.1, -3.9, -2.9, 0.0, 0.0],  # i floor(-0.4)+16 = 15, j -16+16 = 0, k -8+8 = 0
            [3.99, 0.3, 1.99, 0.0, 0.0],  # i 15+16 = 31, j 1+16 = 17, k 4+8 = 12
            [-1.3, 2.6, -0.5, 0.0, 0.0],  # i floor(-5.2)+16 = 10, j 10+16 = 26, k -2+8 = 6
        ],
        dtype=np.float32,
    )
    occ = occupancy(points, TINY)
    assert occ.shape == (13, 32, 32) and occ.dtype == bool
    expected = {(8, 16, 16), (0, 15, 0), (12, 31, 17), (6, 10, 26)}
    assert set(map(tuple, np.argwhere(occ).tolist())) == expected


def test_crop_is_strict_at_every_face():
    on_faces = np.array(
        [
            [4.0, 0.1, 0.1],
            [-4.0, 0.1, 0.1],
            [0.1, 4.0, 0.1],
            [0.1, -4.0, 0.1],
            [0.1, 0.1, 2.0],
            [0.1, 0.1, -3.0],
        ]
    )
    assert not occupancy(on_faces, TINY).any()
    just_inside = np.array([[-3.999, -3.999, -2.999], [3.999, 3.999, 1.999]])
    occ = occupancy(just_inside, TINY)
    assert set(map(tuple, np.argwhere(occ).tolist())) == {(0, 0, 0), (12, 31, 31)}


def test_default_grid_layout_is_z_h_w():
    # i = floor(-127.6) + 128 = 0 (x -> H), j = floor(127.6) + 128 = 255 (y -> W), k = 8.
    occ = occupancy(np.array([[-31.9, 31.9, 0.0]]))
    assert occ.shape == (13, 256, 256)
    assert np.argwhere(occ).tolist() == [[8, 0, 255]]


def test_no_points_gives_an_empty_grid():
    assert not occupancy(np.zeros((0, 4)), TINY).any()


def test_bad_points_are_refused():
    with pytest.raises(ValueError, match=r"\[N, >=3\]"):
        occupancy(np.zeros((5, 2)), TINY)
    with pytest.raises(ValueError, match="numeric"):
        occupancy(np.array([["a", "b", "c"]]), TINY)


def test_voxelise_frames_equals_occupancy_of_each_frame():
    grid = Grid(x_range=(-4.0, 4.0), y_range=(-4.0, 4.0))
    frames = [random_points(300, seed=k, columns=4) for k in range(3)]
    # Points on the crop bounds (strict: dropped), on cell edges, on the lowest height bin.
    frames[0][:4, :3] = [[-4.0, 0.0, 0.0], [4.0, 0.0, 0.0], [0.25, 0.5, -2.9], [0.0, 0.0, 1.9]]
    frames.append(np.zeros((0, 3), dtype=np.float32))  # an empty sweep
    got = voxelise_frames(frames, grid)
    assert got.shape == (4, 32, 32, 13) and got.dtype == np.uint8
    want = np.stack([occupancy(f, grid) for f in frames])  # [T, Z, H, W]
    np.testing.assert_array_equal(got.transpose(0, 3, 1, 2).astype(bool), want)
    # By hand: x 0.3 -> cell floor(1.2) + 16 = 17, y -0.1 -> -1 + 16 = 15,
    # z 0.5 -> floor(1.25) - floor(-7.5) = 1 + 8 = 9.
    one = voxelise_frames([np.array([[0.3, -0.1, 0.5]], dtype=np.float32)], grid)
    assert np.argwhere(one).tolist() == [[0, 17, 15, 9]]
    # The ego square: |x| < 1 and |y| < 1 dropped, (1.0, 0.5) kept (strict).
    close = voxelise_frames(frames, grid, remove_close=1.0)
    kept = [f[~((np.abs(f[:, 0]) < 1.0) & (np.abs(f[:, 1]) < 1.0))] for f in frames]
    want = np.stack([occupancy(f, grid) for f in kept])
    np.testing.assert_array_equal(close.transpose(0, 3, 1, 2).astype(bool), want)
    assert close.sum() < got.sum()
    edge = np.array([[1.0, 0.5, 0.0], [0.99, -0.99, 0.0]], dtype=np.float32)
    assert voxelise_frames([edge], grid, remove_close=1.0).sum() == 1
    # Frames moved by a rigid transform first: as transform_points, then occupancy.
    yaw = 0.3
    m = np.eye(4)
    m[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    m[:3, 3] = [0.7, -1.1, 0.05]
    moved = voxelise_frames(frames, grid, remove_close=1.0, transforms=[m, None, m, None])
    ref = [transform_points(m, f) if k in (0, 2) else f for k, f in enumerate(frames)]
    ref = [f[~((np.abs(f[:, 0]) < 1.0) & (np.abs(f[:, 1]) < 1.0))] for f in ref]
    np.testing.assert_array_equal(
        moved.transpose(0, 3, 1, 2).astype(bool), np.stack([occupancy(f, grid) for f in ref])
    )
    # The planar order [T, Z, H, W] holds the same voxels.
    planar = voxelise_frames(frames, grid, remove_close=1.0, transforms=[m, None, m, None],
                             planar=True)  # fmt: skip
    assert planar.shape == (4, 13, 32, 32)
    np.testing.assert_array_equal(planar, moved.transpose(0, 3, 1, 2))
    with pytest.raises(ValueError, match="frame 0"):
        voxelise_frames([np.zeros((3, 2))], grid)
    with pytest.raises(ValueError, match="2 transforms for 4 frames"):
        voxelise_frames(frames, grid, transforms=[None, None])


def test_cell_count_is_the_grid_shape():
    # 64 / 0.25 = 256 exactly (the rounding keeps it from 257); 5 / 0.4 = 12.5 -> 13.
    assert cell_count(-32.0, 32.0, 0.25) == 256
    assert cell_count(-3.0, 2.0, 0.4) == 13
    assert Grid().shape_xyz == (256, 256, 13) and Grid().Z == 13
