"""Data at scale: lazy, bounded-memory reading of a scene-sharded cache; caches and MLflow
artifacts behind URIs (``file://``, fsspec ``memory://``).

Parallel preprocessing over scenes (``workers``) is checked in ``test_preprocess.py``
(``test_two_workers_give_the_same_cache``).
"""

from __future__ import annotations

import gc
from pathlib import Path

import fsspec
import numpy as np
import pytest
import torch

from motionnet_pl.data import cache
from motionnet_pl.data.cache import CacheError
from motionnet_pl.data.dataset import ClipDataset
from motionnet_pl.data.grid import Grid

MIB = 2**20


def rss_bytes() -> int:
    """Resident set size of this process (VmRSS of /proc/self/status), bytes."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    raise RuntimeError("no VmRSS in /proc/self/status")


def make_clip(grid: Grid, frames: int, steps: int, seed: int) -> dict[str, np.ndarray]:
    """A clip with every cell non-empty and random displacements (they do not compress, so
    the file is about as large as its ``disp`` array: H * W * steps * 2 * 4 bytes)."""
    rng = np.random.default_rng(seed)
    hw = grid.H * grid.W
    voxels = frames * grid.Z * hw
    cls = rng.integers(0, 5, hw)
    return {
        "occ": np.unique(rng.integers(0, voxels, voxels // 50)).astype(np.uint32),
        "cells": np.arange(hw, dtype=np.int32),
        "cat": np.eye(5, dtype=np.float32)[cls],
        "instance": np.zeros(hw, dtype=np.int32),
        "state": (rng.random(hw) < 0.1).astype(np.uint8),
        "disp": rng.normal(0.0, 1.0, (hw, steps, 2)).astype(np.float32),
        "valid": np.ones((hw, steps), dtype=bool),
        "sensor_to_global": np.eye(4),
        "timestamp": np.array(0, dtype=np.int64),
        "shape": np.array([frames, grid.Z, grid.H, grid.W], dtype=np.int64),
    }


def write_cache(
    out: Path, grid: Grid, scenes: int, clips_per_scene: int, frames: int = 5, steps: int = 20
) -> list[str]:
    """A scene-sharded cache (``<out>/train/<scene>/<clip>.npz`` and ``manifest.json``); one
    random clip written under every id. Returns the clip ids."""
    clip = make_clip(grid, frames, steps, seed=0)
    ids = [
        f"scene-{s:04d}_{10 * (c + 3):04d}" for s in range(scenes) for c in range(clips_per_scene)
    ]
    for cid in ids:
        cache.write_clip(cache.clip_path(out, "train", cid), clip)
    config = {"grid": grid.to_dict(), "num_frames": frames, "future_steps": steps}
    manifest = {
        "config": config,
        "fingerprint": cache.fingerprint(config),
        "splits": {"train": {"clips": ids, "pairs": []}},
    }
    cache.write_manifest(out, manifest)
    return ids


def test_iterating_a_cache_larger_than_the_memory_budget_keeps_rss_bounded(tmp_path):
    """24 clips of a 128 x 128 grid: ~2.4 MiB each on disk (57 MiB in all) and ~7.6 MiB each
    as tensors (bev 5*13*128*128*4 B = 4.2 MiB, disp 20*2*128*128*4 B = 2.5 MiB, ...): holding
    the cache in memory would take 57 MiB, its items 180 MiB; reading one at a time stays
    within a budget of 40 MiB."""
    budget = 40 * MIB
    grid = Grid(x_range=(-16, 16), y_range=(-16, 16))
    ids = write_cache(tmp_path, grid, scenes=6, clips_per_scene=4)
    on_disk = sum(p.stat().st_size for p in tmp_path.rglob("*.npz"))
    assert on_disk > 1.25 * budget, on_disk / MIB
    assert sorted(p.parent.name for p in tmp_path.glob("train/*/*.npz"))[::4] == [
        f"scene-{s:04d}" for s in range(6)
    ]

    ds = ClipDataset(tmp_path, "train")
    assert len(ds) == len(ids) == 24
    first = ds[0]  # warm up the allocator and the imports before the baseline
    item_bytes = sum(v.numel() * v.element_size() for v in first.values() if torch.is_tensor(v))
    assert item_bytes * len(ds) > 4 * budget
    del first
    gc.collect()
    base = rss_bytes()
    peak = base
    seen = 0
    for i in range(len(ds)):
        item = ds[i]
        seen += int(item["non_empty"].sum())
        peak = max(peak, rss_bytes())
        del item
    assert seen == len(ds) * grid.H * grid.W  # every item was really decoded
    assert peak - base < budget, f"RSS grew by {(peak - base) / MIB:.1f} MiB"


def small_cache(out: Path) -> list[str]:
    return write_cache(out, Grid(x_range=(-2, 2), y_range=(-2, 2)), scenes=2, clips_per_scene=1)


def assert_same_items(a: ClipDataset, b: ClipDataset) -> None:
    assert len(a) == len(b)
    for i in range(len(a)):
        x, y = a[i], b[i]
        assert x["clip_id"] == y["clip_id"]
        for key in ("bev", "disp", "valid", "cat", "non_empty", "state"):
            assert torch.equal(x[key], y[key]), key


def test_a_cache_reads_the_same_through_a_file_uri(tmp_path):
    small_cache(tmp_path)
    uri = tmp_path.as_uri()
    assert uri.startswith("file:///")
    remote = ClipDataset(uri, "train")
    assert str(cache.clip_path(uri, "train", "scene-0001_0030")) == (
        f"{uri}/train/scene-0001/scene-0001_0030.npz"
    )
    assert_same_items(remote, ClipDataset(tmp_path, "train"))


@pytest.fixture
def memory_cache(tmp_path):
    """The small cache copied to fsspec's in-memory filesystem (as it would be to a bucket)."""
    small_cache(tmp_path)
    fs = fsspec.filesystem("memory")
    url = "memory://motionnet-test-cache"
    fs.put(str(tmp_path), url, recursive=True)
    yield url
    fs.rm(url, recursive=True)


def test_a_cache_reads_the_same_from_an_fsspec_memory_uri(memory_cache, tmp_path):
    assert_same_items(ClipDataset(memory_cache, "train"), ClipDataset(tmp_path, "train"))


def test_a_missing_or_corrupt_remote_clip_is_named_by_its_url(memory_cache):
    fs = fsspec.filesystem("memory")
    ds = ClipDataset(memory_cache, "train")
    url = f"{memory_cache}/train/scene-0000/scene-0000_0030.npz"
    fs.pipe(url, b"PK\x03\x04 not a zip")
    with pytest.raises(CacheError, match=f"{url}: corrupt or truncated"):
        ds[0]
    fs.rm(url)
    with pytest.raises(CacheError, match=f"{url}: cache file is missing"):
        ds[0]
    with pytest.raises(CacheError, match="memory://nowhere/manifest.json: file is missing"):
        ClipDataset("memory://nowhere", "train")


def test_a_remote_manifest_with_a_wrong_fingerprint_is_refused(memory_cache):
    fs = fsspec.filesystem("memory")
    url = f"{memory_cache}/manifest.json"
    fs.pipe(url, fs.cat(url).replace(b'"fingerprint": "', b'"fingerprint": "0'))
    with pytest.raises(CacheError, match="fingerprint does not match"):
        ClipDataset(memory_cache, "train")


def test_mlflow_artifacts_go_to_a_file_uri_artifact_location(tmp_path):
    """``logger.artifact_location=file:///...`` (the form of ``s3://bucket/prefix``): the
    experiment stores its runs' artifacts there, the tracking store stays SQLite."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from hydra.utils import instantiate

    from motionnet_pl.config.compose import CONF_DIR
    from motionnet_pl.tracking.runs import log_artifact
    from motionnet_pl.tracking.store import check_tracking_uri

    store = tmp_path / "artifact-store"
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose(
            "train",
            overrides=[
                f"paths.root_dir={tmp_path}",
                "logger.experiment_name=uri",
                f"logger.tracking_uri=sqlite:///{tmp_path}/db/mlflow.db",
                f"logger.artifact_location={store.as_uri()}",
            ],
        )
    check_tracking_uri(cfg.logger.tracking_uri)
    logger = instantiate(cfg.logger)
    table = tmp_path / "eval_table.md"
    table.write_text("| Method |\n")
    log_artifact(logger, table)
    logger.finalize("success")
    stored = store / logger.run_id / "artifacts" / "eval_table.md"
    assert stored.read_text() == "| Method |\n"
    assert logger.experiment.get_run(logger.run_id).info.artifact_uri == (
        f"{store.as_uri()}/{logger.run_id}/artifacts"
    )


def test_load_cache_reads_a_file_uri_cache_and_checks_its_config(tmp_path):
    from motionnet_pl.data.cache_index import load_cache

    small_cache(tmp_path)
    uri = tmp_path.as_uri()
    manifest = load_cache(uri)
    assert manifest["fingerprint"] == load_cache(tmp_path)["fingerprint"]
    frames = manifest["config"]["num_frames"]
    assert load_cache(uri, {"num_frames": frames})["splits"] == manifest["splits"]
    with pytest.raises(CacheError, match=f"num_frames={frames}, requested {frames + 1}"):
        load_cache(uri, {"num_frames": frames + 1})
