"""The BEV grid: cell counts, the authors' index convention, the strict crop."""

from __future__ import annotations

import numpy as np
import pytest

from motionnet_pl.data.grid import Grid


def test_the_paper_grid_is_256_by_256_by_13():
    g = Grid()
    assert (g.H, g.W, g.Z) == (256, 256, 13)  # 64 m / 0.25 m; 5 m / 0.4 m rounded up


def test_cell_index_follows_floor_c_over_size_minus_floor_lo_over_size():
    g = Grid(x_range=(-1.0, 1.0), y_range=(-1.0, 1.0), z_range=(-1.0, 1.0), voxel_size=(0.5,) * 3)
    pts = np.array([[-0.99, 0.0, 0.49], [0.5, -0.5, -0.5], [0.999, 0.2, 0.0]])
    idx, mask = g.cell_index(pts)
    # floor(-0.99 / 0.5) - floor(-1 / 0.5) = -2 + 2 = 0; floor(0.49 / 0.5) + 2 = 2; ...
    assert idx.tolist() == [[0, 2, 2], [3, 1, 1], [3, 2, 2]]
    assert mask.tolist() == [True, True, True]


def test_points_on_or_outside_the_crop_border_are_masked():
    g = Grid(x_range=(-1.0, 1.0), y_range=(-1.0, 1.0), z_range=(-1.0, 1.0), voxel_size=(0.5,) * 3)
    pts = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 0, 1.5], [0.1, 0.1, 0.1]])
    assert g.crop_mask(pts).tolist() == [False, False, False, True]
    assert g.cell_index(pts)[1].tolist() == [False, False, False, True]


def test_cell_centres_are_half_a_cell_in_from_the_lower_edge():
    g = Grid(x_range=(-1.0, 1.0), y_range=(0.0, 1.0), z_range=(0.0, 1.0), voxel_size=(0.5,) * 3)
    xs, ys = g.cell_centres()
    np.testing.assert_allclose(xs, [-0.75, -0.25, 0.25, 0.75])
    np.testing.assert_allclose(ys, [0.25, 0.75])


def test_yaml_lists_become_a_hashable_grid_and_round_trip_through_a_dict():
    g = Grid(x_range=[-2, 2], y_range=[-2, 2], z_range=[-1, 1], voxel_size=[1, 1, 1])
    assert hash(g) == hash(Grid(**g.to_dict()))
    assert g.to_dict()["voxel_size"] == [1.0, 1.0, 1.0]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [({"x_range": (1.0, -1.0)}, "grid.x_range"), ({"voxel_size": (0.25, 0.0, 0.4)}, "voxel_size")],
)
def test_an_empty_range_or_a_zero_voxel_is_refused_by_name(kwargs, message):
    with pytest.raises(ValueError, match=message):
        Grid(**kwargs)


@pytest.mark.parametrize("grid", [Grid(), Grid(x_range=(-1.3, 0.7), z_range=(-3.1, 1.9))])
def test_axis_index_is_the_floor_formula_and_its_mask_on_any_value(grid):
    # Random values over twice the crop, the crop's borders, cell edges and their neighbours.
    rng = np.random.default_rng(0)
    for axis in range(3):
        lo, hi = (grid.x_range, grid.y_range, grid.z_range)[axis]
        size, n = grid.voxel_size[axis], grid.shape_xyz[axis]
        edges = lo + size * np.arange(-2, n + 3)
        c = np.concatenate([rng.uniform(2 * lo - 1, 2 * hi + 1, 20000), [lo, hi], edges,
                            np.nextafter(edges, -np.inf), np.nextafter(edges, np.inf)])  # fmt: skip
        for values in (c, c.astype(np.float32)):
            want_i = np.floor(values.astype(np.float64) / size).astype(np.int64)
            want_i -= int(np.floor(lo / size))
            v = values.astype(np.float64)
            want_mask = (v > lo) & (v < hi) & (want_i >= 0) & (want_i < n)
            i, mask = grid.axis_index(axis, values)
            assert np.array_equal(i, want_i) and np.array_equal(mask, want_mask)
