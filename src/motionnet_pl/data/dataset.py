"""Cached clips as torch items and batches (ARCHITECTURE.md "Batches").

One item (no batch axis):

    bev               float   [T, Z, H, W]   occupancy, oldest frame first
    disp              float32 [F, 2, H, W]   absolute displacement to each future step, metres
    valid             bool    [F, H, W]
    cat               float32 [5, H, W]      soft class vector
    non_empty         bool    [H, W]
    instance          int64   [H, W]         scene-global instance id (0 = none)
    state             int64   [H, W]         0 static, 1 moving
    sensor_to_global  float64 [4, 4]
    clip_id           str
    pair              dict of the same keys: the clip one sweep later (train pairs only)
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from motionnet_pl.data import cache
from motionnet_pl.data.cache import CacheError
from motionnet_pl.data.grid import Grid
from motionnet_pl.data.preprocess import load_cache
from motionnet_pl.data.targets import densify_targets

TENSOR_KEYS = ("bev", "disp", "valid", "cat", "non_empty", "instance", "state", "sensor_to_global")


class ClipDataset(Dataset):
    """The clips (or, with ``pairs``, the train pairs) of one split of a cache.

    ``manifest`` defaults to the cache's own (``load_cache``); ``dtype`` is the float type of
    ``bev``; ``limit`` keeps only the first ``limit`` items (tests, quick runs).
    """

    def __init__(
        self,
        cache_dir: str | Path,
        split: str,
        manifest: dict | None = None,
        pairs: bool = False,
        dtype: torch.dtype = torch.float32,
        limit: int | None = None,
    ) -> None:
        self.cache_dir = Path(cache_dir)
        self.manifest = load_cache(cache_dir) if manifest is None else manifest
        splits = self.manifest["splits"]
        if split not in splits:
            raise CacheError(
                f"cache at {self.cache_dir} has no split {split!r} (splits: {sorted(splits)})"
            )
        self.split = split
        self.pairs = pairs
        self.dtype = dtype
        cfg = self.manifest["config"]
        self.grid = Grid(**cfg["grid"])
        self.future_steps = int(cfg["future_steps"])
        self.shape = (int(cfg["num_frames"]), self.grid.Z, self.grid.H, self.grid.W)
        if pairs:
            items = [tuple(p) for p in splits[split]["pairs"]]
            if not items and splits[split]["clips"]:
                raise CacheError(
                    f"split {split!r} of the cache at {self.cache_dir} has clips but no train "
                    "pairs: pairs exist for the train split built with train_pairs=True"
                )
        else:
            items = list(splits[split]["clips"])
        self.items = items if limit is None else items[: int(limit)]

    def __len__(self) -> int:
        return len(self.items)

    def load(self, clip_id: str) -> dict:
        """The item dict of one clip (see the module docstring)."""
        path = cache.clip_path(self.cache_dir, self.split, clip_id)
        arrays = cache.read_clip(path, self.shape, self.future_steps)
        bev = np.zeros(int(np.prod(self.shape)), dtype=np.float32)
        bev[arrays["occ"]] = 1.0
        dense = densify_targets(arrays, self.grid)
        item = {"bev": torch.from_numpy(bev.reshape(self.shape)).to(self.dtype)}
        item.update({k: torch.from_numpy(v) for k, v in dense.items()})
        item["sensor_to_global"] = torch.from_numpy(arrays["sensor_to_global"])
        item["clip_id"] = clip_id
        return item

    def __getitem__(self, index: int) -> dict:
        entry = self.items[index]
        if not self.pairs:
            return self.load(entry)
        first, second = entry
        item = self.load(first)
        item["pair"] = self.load(second)
        return item


def collate(items: list[dict]) -> dict:
    """Stack items into a batch: tensors get a leading B axis, ``clip_id`` becomes a list,
    ``pair`` is collated the same way."""
    if not items:
        raise ValueError("collate: no items")
    batch: dict = {}
    for key, value in items[0].items():
        if key == "pair":
            batch[key] = collate([it[key] for it in items])
        elif isinstance(value, torch.Tensor):
            batch[key] = torch.stack([it[key] for it in items])
        else:
            batch[key] = [it[key] for it in items]
    return batch
