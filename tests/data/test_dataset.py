"""ClipDataset, collate and the DataModule, on hand-written cache files and a synthetic world."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from motionnet_pl.data import cache
from motionnet_pl.data.cache import CacheError
from motionnet_pl.data.dataset import ClipDataset, collate
from motionnet_pl.data.grid import Grid

# H = 2 / 0.5 = 4 (x), W = 2.5 / 0.5 = 5 (y), Z = 0.8 / 0.4 = 2; T = 2 frames, F = 3 steps.
GRID = Grid(x_range=(-1, 1), y_range=(-1.25, 1.25), z_range=(-0.4, 0.4), voxel_size=(0.5, 0.5, 0.4))
T, F = 2, 3


def _clip(offset: float, instance: int) -> dict[str, np.ndarray]:
    disp = np.zeros((2, F, 2), np.float32)
    disp[1, :, 0] = [offset, 2 * offset, 3 * offset]
    pose = np.eye(4)
    pose[0, 3] = offset
    return {
        # 7 = (t0, z0, h1, w2); 79 = (t1, z1, h3, w4) in [T, Z, H, W] = [2, 2, 4, 5]
        "occ": np.array([7, 79], np.uint32),
        # 3 = (h0, w3); 19 = (h3, w4)
        "cells": np.array([3, 19], np.int32),
        "cat": np.array([[1, 0, 0, 0, 0], [0, 1, 0, 0, 0]], np.float32),
        "instance": np.array([0, instance], np.int32),
        "state": np.array([0, 1], np.uint8),
        "disp": disp,
        "valid": np.array([[True] * F, [True, True, False]]),
        "sensor_to_global": pose,
        "timestamp": np.array(0, np.int64),
        "shape": np.array([T, GRID.Z, GRID.H, GRID.W], np.int64),
    }


def _write_manifest(root, splits: dict) -> None:
    """The manifest of a cache at ``root`` of this file's grid and frames with ``splits``."""
    config = {"grid": GRID.to_dict(), "num_frames": T, "future_steps": F}
    manifest = {"config": config, "fingerprint": cache.fingerprint(config), "splits": splits}
    cache.write_manifest(root, manifest)


@pytest.fixture()
def small_cache(tmp_path):
    ids = ["s-a_0030", "s-a_0031", "s-a_0040", "s-a_0041"]
    for n, cid in enumerate(ids):
        cache.write_clip(cache.clip_path(tmp_path, "train", cid), _clip(0.1 * (n + 1), 5))
    cache.write_clip(cache.clip_path(tmp_path, "val", "s-b_0030"), _clip(0.5, 2))
    _write_manifest(
        tmp_path,
        {
            "train": {"clips": ["s-a_0030", "s-a_0040"], "pairs": [ids[:2], ids[2:]]},
            "val": {"clips": ["s-b_0030"], "pairs": []},
        },
    )
    return tmp_path


def test_item_layout_and_values(small_cache):
    ds = ClipDataset(small_cache, "train", clips="keyframes")
    assert len(ds) == 2
    item = ds[0]
    assert item["clip_id"] == "s-a_0030"
    expected = {
        "bev": (torch.float32, (T, 2, 4, 5)),
        "disp": (torch.float32, (F, 2, 4, 5)),
        "valid": (torch.bool, (F, 4, 5)),
        "cat": (torch.float32, (5, 4, 5)),
        "non_empty": (torch.bool, (4, 5)),
        "instance": (torch.int64, (4, 5)),
        "state": (torch.int64, (4, 5)),
        "sensor_to_global": (torch.float64, (4, 4)),
    }
    for key, (dtype, shape) in expected.items():
        assert item[key].dtype == dtype, key
        assert tuple(item[key].shape) == shape, key
    bev = item["bev"]
    assert bev.sum() == 2 and bev[0, 0, 1, 2] == 1 and bev[1, 1, 3, 4] == 1
    assert item["non_empty"].nonzero().tolist() == [[0, 3], [3, 4]]
    assert item["cat"][0, 0, 3] == 1 and item["cat"][1, 3, 4] == 1 and item["cat"].sum() == 2
    assert item["instance"][3, 4] == 5 and item["instance"].sum() == 5
    assert item["state"][3, 4] == 1 and item["state"].sum() == 1
    # cell (3, 4) moves 0.1, 0.2, 0.3 m along x; its last step is invalid
    torch.testing.assert_close(item["disp"][:, 0, 3, 4], torch.tensor([0.1, 0.2, 0.3]))
    assert item["disp"][:, 1].abs().sum() == 0
    assert item["valid"][:, 3, 4].tolist() == [True, True, False]
    assert item["valid"][:, 0, 3].tolist() == [True, True, True]
    assert item["valid"].sum() == 5
    assert item["sensor_to_global"][0, 3] == pytest.approx(0.1)


def test_single_clip_training_sees_both_clips_of_every_pair(small_cache):
    every = ClipDataset(small_cache, "train")  # clips="all", the release's single-clip runs
    keyframes = ClipDataset(small_cache, "train", clips="keyframes")
    assert [every[i]["clip_id"] for i in range(len(every))] == [
        "s-a_0030",
        "s-a_0031",
        "s-a_0040",
        "s-a_0041",
    ]
    assert len(every) == 2 * len(keyframes)
    # Batches of 2: twice the steps per epoch.
    steps = [len(DataLoader(ds, batch_size=2, collate_fn=collate)) for ds in (every, keyframes)]
    assert steps == [2, 1]
    assert [ClipDataset(small_cache, "val")[0]["clip_id"]] == ["s-b_0030"]
    with pytest.raises(ValueError, match="train_clips must be one of"):
        ClipDataset(small_cache, "train", clips="pairs")


def test_dtype_option(small_cache):
    item = ClipDataset(small_cache, "val", dtype=torch.float16)[0]
    assert item["bev"].dtype == torch.float16 and item["disp"].dtype == torch.float32


def test_pairs_and_collate(small_cache):
    ds = ClipDataset(small_cache, "train", pairs=True)
    assert len(ds) == 2
    assert ds[1]["clip_id"] == "s-a_0040" and ds[1]["pair"]["clip_id"] == "s-a_0041"
    batch = collate([ds[0], ds[1]])
    assert batch["clip_id"] == ["s-a_0030", "s-a_0040"]
    assert batch["pair"]["clip_id"] == ["s-a_0031", "s-a_0041"]
    assert tuple(batch["bev"].shape) == (2, T, 2, 4, 5)
    assert tuple(batch["pair"]["disp"].shape) == (2, F, 2, 4, 5)
    # clip n (0-based over the 4 files) moves 0.1 * (n + 1) per step: 0.1, 0.2, 0.3, 0.4
    torch.testing.assert_close(batch["disp"][:, 0, 0, 3, 4], torch.tensor([0.1, 0.3]))
    torch.testing.assert_close(batch["pair"]["disp"][:, 0, 0, 3, 4], torch.tensor([0.2, 0.4]))
    torch.testing.assert_close(
        batch["pair"]["sensor_to_global"][:, 0, 3], torch.tensor([0.2, 0.4], dtype=torch.float64)
    )


def test_limit_and_errors(small_cache):
    assert len(ClipDataset(small_cache, "train", limit=1)) == 1
    with pytest.raises(CacheError, match="no split 'test'"):
        ClipDataset(small_cache, "test")
    with pytest.raises(CacheError, match="no train pairs"):
        ClipDataset(small_cache, "val", pairs=True)
    with pytest.raises(CacheError, match="no cache at .*motionnet-data preprocess"):
        ClipDataset(small_cache / "nowhere", "train")


def test_corrupt_clip_names_the_file(small_cache):
    path = cache.clip_path(small_cache, "val", "s-b_0030")
    path.write_bytes(path.read_bytes()[:40])
    with pytest.raises(CacheError, match="s-b_0030.npz"):
        ClipDataset(small_cache, "val")[0]


def test_datamodule_generates_preprocesses_and_batches(tmp_path):
    from motionnet_pl.data.datamodule import MotionNetDataModule

    grid = {"x_range": [-8, 8], "y_range": [-8, 8]}  # H = W = 64, Z = 13
    dm = MotionNetDataModule(
        cache_dir=str(tmp_path / "cache"),
        root=str(tmp_path / "world"),
        # 3.5 s: 71 sweeps, the train scene has pairs (30, 31) and (40, 41), val clip 40 (the
        # release walk: keyframes 0, 20, 40, 60 of which only 40 has 24 back and 20 forward).
        synthetic={"num_scenes": 2, "duration_s": 3.5, "seed": 0, "splits": (0.5, 0.5, 0.0)},
        grid=grid,
        batch_size=2,
        pairs=True,
        limit_clips=2,
        progress=False,
    )
    assert dm.grid.H == 64 and dm.num_frames == 5
    dm.prepare_data()
    assert (tmp_path / "world" / "v1.0-trainval" / "scene.json").is_file()
    dm.setup("fit")
    assert [len(dm.datasets[s]) for s in ("train", "val", "test")] == [2, 1, 0]
    batch = next(iter(dm.train_dataloader()))
    keys = {"bev", "disp", "valid", "cat", "non_empty", "instance", "state", "sensor_to_global"}
    assert set(batch) == keys | {"clip_id", "pair"}
    assert set(batch["pair"]) == keys | {"clip_id"}
    assert tuple(batch["bev"].shape) == (2, 5, 13, 64, 64) and batch["bev"].dtype == torch.float32
    assert tuple(batch["disp"].shape) == (2, 20, 2, 64, 64)
    assert batch["instance"].dtype == torch.int64 and batch["valid"].dtype == torch.bool
    assert sorted(batch["clip_id"]) == ["synth-0000_0030", "synth-0000_0040"]
    assert sorted(batch["pair"]["clip_id"]) == ["synth-0000_0031", "synth-0000_0041"]
    # Empty cells are zero and invalid; the current frame is non-empty where the targets are.
    assert not batch["valid"][~batch["non_empty"][:, None].expand_as(batch["valid"])].any()
    assert batch["non_empty"].sum() > 0
    val = next(iter(dm.val_dataloader()))
    assert val["clip_id"] == ["synth-0001_0040"] and "pair" not in val
    dm.prepare_data()  # resumable: a second call rebuilds nothing and keeps the manifest
    MotionNetDataModule(cache_dir=str(tmp_path / "cache"), grid=grid).setup()
    with pytest.raises(CacheError, match="num_frames=5, requested 3"):
        MotionNetDataModule(cache_dir=str(tmp_path / "cache"), grid=grid, num_frames=3).setup()


def test_calibration_clips_are_spread_over_the_train_split(tmp_path):
    from motionnet_pl.data.dataset import calibration_clips

    ids = [f"s-{scene}_00{k}0" for scene in "abc" for k in (3, 4)]  # 3 scenes, 2 keyframes each
    for n, cid in enumerate(ids):
        cache.write_clip(cache.clip_path(tmp_path, "train", cid), _clip(0.1 * (n + 1), 5))
    _write_manifest(tmp_path, {"train": {"clips": ids, "pairs": []}})
    picked = [c["clip_id"] for c in calibration_clips(tmp_path, 3)]
    assert picked == ["s-a_0030", "s-b_0030", "s-c_0030"]  # every scene, not the first two
    assert [c["clip_id"] for c in calibration_clips(tmp_path, 10)] == ids  # all there are
    first = next(iter(calibration_clips(tmp_path, 1)))
    assert tuple(first["bev"].shape) == (1, T, GRID.Z, GRID.H, GRID.W)
