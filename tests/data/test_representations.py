"""Input representations: input grids, point arrays in the cache, items and batches."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from motionnet_pl.data.clips import ClipSettings
from motionnet_pl.data.datamodule import cache_variant_name
from motionnet_pl.data.dataset import ClipDataset, collate
from motionnet_pl.data.grid import Grid
from motionnet_pl.data.preprocess import preprocess
from motionnet_pl.data.representation import (
    cap_points,
    dequantise_points,
    input_grid,
    point_tensor,
    quantise_points,
    xy_factor,
)
from motionnet_pl.data.synth import generate_dataset

GRID = Grid(x_range=(-4.0, 4.0), y_range=(-4.0, 4.0))  # 32 x 32 x 13


def test_input_grids_of_table4():
    g = Grid()
    fine = input_grid(g, (0.5, 0.5, 0.5))  # 0.125 x 0.125 x 0.2 m: 512 x 512 x ceil(5 / 0.2)
    assert (fine.H, fine.W, fine.Z) == (512, 512, 25) and xy_factor(g, fine) == (2, 1)
    coarse_z = input_grid(g, (1.0, 1.0, 1.5))  # 0.6 m: ceil(8.33) = 9 bins
    assert (coarse_z.H, coarse_z.Z) == (256, 9) and xy_factor(g, coarse_z) == (1, 1)
    assert xy_factor(g, input_grid(g, (2.0, 2.0, 1.0))) == (1, 2)
    assert input_grid(g) is g
    with pytest.raises(ValueError, match="integer multiples"):
        input_grid(g, (0.75, 0.75, 1.0))


def test_quantised_points_round_trip_within_a_millimetre():
    pts = np.array([[-3.99, 3.99, -2.99, 7.0], [0.1234, -1.5, 1.99, 255.0]], dtype=np.float32)
    xyz, inten = quantise_points(pts, GRID)
    assert xyz.dtype == np.uint16 and inten.dtype == np.float16
    back = dequantise_points(xyz, inten, GRID)
    # 8 m / 65535 = 0.12 mm steps in x, y; 5 m / 65535 in z.
    assert np.abs(back[:, :3] - pts[:, :3]).max() < 1e-3
    assert back[:, 3].tolist() == [7.0, 255.0]


def test_point_tensor_layout_by_hand():
    pts = np.array([[1, 0, 0, 1], [2, 0, 0, 2], [3, 0, 0, 3]], dtype=np.float32)
    xyz, inten = quantise_points(pts, GRID)
    out = point_tensor(xyz, inten, np.array([2, 0, 1]), GRID)  # T = 3 frames, P = 2
    assert out.shape == (3, 2, 5)
    assert out[:, :, 4].tolist() == [[1, 1], [0, 0], [1, 0]]
    assert np.allclose(out[0, :, 3], [1, 2]) and np.allclose(out[2, 0, 3], 3)
    assert np.allclose(out[2, 0, 0], 3.0, atol=1e-3) and not out[1].any()


def test_cap_points_keeps_evenly_spaced_rows():
    pts = np.arange(10)[:, None].astype(np.float32)
    assert cap_points(pts, 4)[:, 0].tolist() == [0, 3, 6, 9]
    assert len(cap_points(pts, 0)) == 10


def test_cache_variant_names():
    assert cache_variant_name(ClipSettings(GRID)) == ""
    assert cache_variant_name(ClipSettings(GRID, ego_compensation=False)) == "sync-none"
    s = ClipSettings(GRID, sync="icp", representation="voxel", input_voxel_scale=(0.5, 0.5, 1))
    assert cache_variant_name(s) == "sync-icp_points_in0.5-0.5-1"


def test_collate_pads_point_clouds():
    a = {"bev": torch.ones(2, 3, 5), "clip_id": "a"}
    b = {"bev": torch.ones(2, 1, 5), "clip_id": "b"}
    batch = collate([a, b])
    assert batch["bev"].shape == (2, 2, 3, 5)
    assert batch["bev"][1, :, :, 4].tolist() == [[1, 0, 0], [1, 0, 0]]


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    path = tmp_path_factory.mktemp("world")
    generate_dataset(path, num_scenes=1, duration_s=2.5, seed=2, progress=False, splits=(1, 0, 0))
    return path


def test_points_and_scaled_occupancy_in_cache_and_items(root, tmp_path):
    common = dict(grid=GRID, progress=False, history_train=17, train_pairs=False)
    base = preprocess(root, tmp_path / "bev", **common)
    pts = preprocess(root, tmp_path / "pts", representation="pillar", max_points=500, **common)
    fine = preprocess(root, tmp_path / "fine", input_voxel_scale=(0.5, 0.5, 1.0), **common)
    assert "points" not in base["config"] and "input_grid" not in base["config"]
    assert pts["config"]["points"] == {"max_points": 500}
    assert fine["config"]["input_grid"]["voxel_size"] == [0.125, 0.125, 0.4]

    item0 = ClipDataset(tmp_path / "bev", "train")[0]
    item = ClipDataset(tmp_path / "pts", "train")[0]
    t, p, f = item["bev"].shape
    assert (t, f) == (5, 5) and 0 < p <= 500
    valid = item["bev"][..., 4] > 0
    xyz = item["bev"][..., :3][valid]
    assert (xyz[:, :2].abs() < 4).all() and (xyz[:, 2] > -3).all() and (xyz[:, 2] < 2).all()
    # Targets do not depend on the representation.
    for key in ("disp", "cat", "non_empty", "valid"):
        assert torch.equal(item[key], item0[key])

    item_f = ClipDataset(tmp_path / "fine", "train")[0]
    assert item_f["bev"].shape == (5, 13, 64, 64) and item_f["disp"].shape[-2:] == (32, 32)
    # Every occupied coarse cell holds an occupied fine cell and vice versa.
    coarse = item0["bev"].amax(1)
    fine_xy = item_f["bev"].amax(1).view(5, 32, 2, 32, 2).amax((2, 4))
    assert torch.equal(coarse, fine_xy)
