"""Cached clips as torch items and batches (ARCHITECTURE.md "Batches").

One item (no batch axis):

    bev               float   [T, Z, H, W]   occupancy, oldest frame first (Z, H, W of the input
                                             grid, see representation.py); with a point
                              float32 [T, P, 5]  representation (voxel, pillar): each frame's
                                             points x, y, z, intensity, 1 (0 = padding)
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

import logging
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from motionnet_pl.data import cache
from motionnet_pl.data.cache import CacheError
from motionnet_pl.data.cache_index import load_cache
from motionnet_pl.data.grid import Grid
from motionnet_pl.data.representation import point_tensor
from motionnet_pl.data.targets import densify_targets

log = logging.getLogger(__name__)

CLIP_CHOICES = ("all", "keyframes")
TENSOR_KEYS = ("bev", "disp", "valid", "cat", "non_empty", "instance", "state", "sensor_to_global")


class ClipDataset(Dataset):
    """The clips (or, with ``pairs``, the train pairs) of one split of a cache.

    ``manifest`` defaults to the cache's own (``load_cache``); ``dtype`` is the float type of
    ``bev``; ``limit`` keeps only the first ``limit`` items (tests, quick runs).
    ``clips`` (single clips only): ``"all"`` gives every clip file of the split, both clips of
    each train pair included (the release trains its single-clip runs on 2 clips per pair);
    ``"keyframes"`` one clip per keyframe (the first clip of each pair).
    ``on_bad_clip``: a clip file that fails validation (truncated, edited, NaN, shape other than
    the manifest's) raises ``CacheError`` naming the file (``"raise"``), or (``"skip"``) is
    counted in ``bad_clips`` (clip id -> reason, per process), logged once, and replaced by the
    next good item, so batches keep their size.
    """

    def __init__(
        self,
        cache_dir: str | Path,
        split: str,
        manifest: dict | None = None,
        pairs: bool = False,
        dtype: torch.dtype = torch.float32,
        limit: int | None = None,
        on_bad_clip: str = "raise",
        clips: str = "all",
    ) -> None:
        if on_bad_clip not in ("raise", "skip"):
            raise ValueError(f"on_bad_clip must be 'raise' or 'skip', got {on_bad_clip!r}")
        if clips not in CLIP_CHOICES:
            raise ValueError(f"data.train_clips must be one of {CLIP_CHOICES}, got {clips!r}")
        self.on_bad_clip = on_bad_clip
        self.bad_clips: dict[str, str] = {}
        # A URI (file://, memory://, s3://, ...) is read through fsspec, clip by clip.
        remote = cache.is_uri(cache_dir)
        self.cache_dir = cache_dir if remote else Path(cache_dir)
        if manifest is None and remote:
            manifest = cache.read_manifest(cache_dir, verify=True)
        elif manifest is None:
            manifest = load_cache(cache_dir)
        self.manifest = manifest
        splits = self.manifest["splits"]
        if split not in splits:
            raise CacheError(
                f"cache at {self.cache_dir} has no split {split!r} (splits: {sorted(splits)})"
            )
        self.split = split
        # Manifests written before per-clip hashes have none: those clips are not hash-checked.
        self._hashes: dict[str, str] = dict(splits[split].get("sha256", {}))
        self.pairs = pairs
        self.dtype = dtype
        cfg = self.manifest["config"]
        self.grid = Grid(**cfg["grid"])
        self.future_steps = int(cfg["future_steps"])
        self.shape = (int(cfg["num_frames"]), self.grid.Z, self.grid.H, self.grid.W)
        # Settings added after the first cache format: absent keys mean the defaults.
        self.input_grid = Grid(**cfg["input_grid"]) if "input_grid" in cfg else self.grid
        g = self.input_grid
        self.input_shape = (self.shape[0], g.Z, g.H, g.W)
        self.points = "points" in cfg
        self._require = (("input_shape",) if "input_grid" in cfg else ()) + (
            cache.POINT_KEYS if self.points else ()
        )
        if pairs:
            items = [tuple(p) for p in splits[split]["pairs"]]
            if not items and splits[split]["clips"]:
                raise CacheError(
                    f"split {split!r} of the cache at {self.cache_dir} has clips but no train "
                    "pairs: pairs exist for the train split built with train_pairs=True"
                )
        elif clips == "all":
            items = _every_clip(splits[split]["clips"], splits[split].get("pairs", []))
        else:
            items = list(splits[split]["clips"])
        self.items = items if limit is None else items[: int(limit)]

    def __len__(self) -> int:
        return len(self.items)

    def load(self, clip_id: str) -> dict:
        """The item dict of one clip (see the module docstring)."""
        path = cache.clip_path(self.cache_dir, self.split, clip_id)
        arrays = cache.read_clip(
            path,
            self.shape,
            self.future_steps,
            self.input_shape,
            self._require,
            sha256=self._hashes.get(clip_id),
        )
        if self.points:
            # Coordinates stay float32 whatever ``dtype``: float16 would blur them by ~2 cm.
            pts = point_tensor(
                arrays["points_xyz"],
                arrays["points_intensity"],
                arrays["points_count"],
                self.grid,
            )
            item = {"bev": torch.from_numpy(pts)}
        else:
            bev = np.zeros(int(np.prod(self.input_shape)), dtype=np.float32)
            bev[arrays["occ"]] = 1.0
            item = {"bev": torch.from_numpy(bev.reshape(self.input_shape)).to(self.dtype)}
        dense = densify_targets(arrays, self.grid)
        item.update({k: torch.from_numpy(v) for k, v in dense.items()})
        item["sensor_to_global"] = torch.from_numpy(arrays["sensor_to_global"])
        item["clip_id"] = clip_id
        return item

    def __getitem__(self, index: int) -> dict:
        if self.on_bad_clip == "raise":
            return self._get(index)
        for step in range(len(self.items)):
            i = (index + step) % len(self.items)
            try:
                return self._get(i)
            except CacheError as err:
                key = str(self.items[i])
                if key not in self.bad_clips:
                    log.warning("skipping bad clip %s (on_bad_clip=skip): %s", key, err)
                self.bad_clips[key] = str(err)
        raise CacheError(
            f"every item of split {self.split!r} of the cache at {self.cache_dir} failed "
            f"validation ({len(self.bad_clips)} bad clips, e.g. "
            f"{next(iter(self.bad_clips.values()))})"
        )

    def _get(self, index: int) -> dict:
        entry = self.items[index]
        if not self.pairs:
            return self.load(entry)
        first, second = entry
        item = self.load(first)
        item["pair"] = self.load(second)
        return item


def calibration_clips(cache_dir: str | Path, limit: int, manifest: dict | None = None):
    """``limit`` keyframe clips of the train split of a cache, evenly spaced over it in cache
    order (every scene, not the first few), as ``{"bev" [1, T, Z, H, W], "clip_id"}``: what
    int8 calibrates on. ``CacheError`` naming the cache when it has no train clip."""
    manifest = load_cache(cache_dir) if manifest is None else manifest
    if not manifest["splits"].get("train", {}).get("clips"):
        raise CacheError(
            f"cache at {cache_dir}: no train clips to calibrate int8 on "
            "(preprocess the train split, or pass calibration clips)"
        )
    train = ClipDataset(cache_dir, "train", manifest=manifest, clips="keyframes")
    count = min(limit, len(train))
    for k in range(count):
        item = train[k * len(train) // count]
        yield {"bev": item["bev"][None], "clip_id": item["clip_id"]}


def _every_clip(clips: list[str], pairs: list[list[str]]) -> list[str]:
    """The keyframe clips, each followed by the second clip of its pair when it has one."""
    second = {first: later for first, later in pairs}
    out = []
    for clip in clips:
        out.append(clip)
        if clip in second:
            out.append(second[clip])
    return out


def collate(items: list[dict]) -> dict:
    """Stack items into a batch: tensors get a leading B axis, ``clip_id`` becomes a list,
    ``pair`` is collated the same way. Point tensors ``bev [T, P, 5]`` of different ``P`` are
    zero-padded (valid column 0) to the batch's largest."""
    if not items:
        raise ValueError("collate: no items")
    batch: dict = {}
    for key, value in items[0].items():
        if key == "pair":
            batch[key] = collate([it[key] for it in items])
        elif key == "bev" and value.dim() == 3:
            batch[key] = _pad_points([it[key] for it in items])
        elif isinstance(value, torch.Tensor):
            batch[key] = torch.stack([it[key] for it in items])
        else:
            batch[key] = [it[key] for it in items]
    return batch


def _pad_points(points: list[torch.Tensor]) -> torch.Tensor:
    """``[T, P_i, 5]`` tensors -> ``[B, T, max P_i, 5]``, zero rows as padding."""
    p = max(x.shape[1] for x in points)
    out = points[0].new_zeros((len(points), points[0].shape[0], p, points[0].shape[2]))
    for b, x in enumerate(points):
        out[b, :, : x.shape[1]] = x
    return out


def concat_clips(first: dict, second: dict) -> dict:
    """Two batches of clips as one (``[B1 + B2, ...]``, ``clip_id`` lists joined), e.g. the two
    clips of each train pair as one batch of 2B: ``concat_clips(batch, batch["pair"])``.

    Keys other than ``TENSOR_KEYS`` and ``clip_id`` (such as ``pair``) are left out. Point
    tensors ``bev [B, T, P, 5]`` of different ``P`` are zero-padded to the larger first.
    """
    out: dict = {}
    for key in TENSOR_KEYS:
        if key not in first:
            continue
        a, b = first[key], second[key]
        if key == "bev" and a.dim() == 4 and a.shape[2] != b.shape[2]:
            p = max(a.shape[2], b.shape[2])
            a, b = (torch.nn.functional.pad(x, (0, 0, 0, p - x.shape[2])) for x in (a, b))
        out[key] = torch.cat([a, b])
    if "clip_id" in first:
        out["clip_id"] = list(first["clip_id"]) + list(second["clip_id"])
    return out
