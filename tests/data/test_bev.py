"""Occupancy grid: cell indices worked out by hand from SPEC section 1."""

import numpy as np
import pytest

from motionnet_pl.data.bev import occupancy
from motionnet_pl.data.grid import Grid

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
