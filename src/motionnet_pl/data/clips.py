"""What a clip is (``ClipSettings``: frames, gap, grid, future steps, representation) and
building one from a scene's sweeps (``ClipBuilder``)."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from motionnet_pl.data.bev import EGO_SQUARE, occupancy
from motionnet_pl.data.geometry import transform_boxes
from motionnet_pl.data.grid import Grid
from motionnet_pl.data.nuscenes import (
    NuScenesReader,
)
from motionnet_pl.data.representation import (
    POINT_REPRESENTATIONS,
    cap_points,
    check_representation,
    input_grid,
    quantise_points,
)
from motionnet_pl.data.sync import ICPSettings, resolve_sync, synchronised_frames
from motionnet_pl.data.targets import compute_sparse_targets


@dataclass(frozen=True)
class ClipSettings:
    """What a clip is: grid, input frames and their spacing (sweeps), future steps (sweeps).

    The one home of these settings and their defaults: the data config's keys of the same
    names, ``motionnet-data preprocess``'s options, ``preprocess``, the DataModule and the
    streaming predictor all build one of these (``from_config`` from a mapping such as the
    data config a checkpoint carries).

    ``sync`` (``gt``, ``none``, ``icp``; None: from ``ego_compensation``, see
    ``sync.resolve_sync``) moves the past sweeps into the current frame; after construction it
    holds the effective mode and ``ego_compensation`` is ``sync != "none"``. ``representation``
    (``bev``, ``voxel``, ``pillar``) and ``input_voxel_scale`` (input voxel = grid voxel x scale)
    choose the input; ``max_points`` caps the points kept per frame for the point encoders
    (0 = all). ``strict_categories`` False maps category names outside the official list to
    "others" (``classes.category_to_class``) instead of dropping the clips that show them.
    """

    grid: Grid = field(default_factory=Grid)
    num_frames: int = 5
    frame_spacing: int = 4
    future_steps: int = 20
    ego_compensation: bool = True
    sync: str | None = None
    representation: str = "bev"
    input_voxel_scale: tuple[float, float, float] = (1.0, 1.0, 1.0)
    max_points: int = 0
    icp: ICPSettings = field(default_factory=ICPSettings)
    strict_categories: bool = True

    def __post_init__(self) -> None:
        if isinstance(self.grid, Mapping):  # a config's grid (its ``_target_`` left out)
            grid = {k: v for k, v in self.grid.items() if not str(k).startswith("_")}
            object.__setattr__(self, "grid", Grid(**grid))
        if isinstance(self.icp, Mapping):
            object.__setattr__(self, "icp", ICPSettings(**self.icp))
        for name in ("num_frames", "frame_spacing", "future_steps", "max_points"):
            object.__setattr__(self, name, int(getattr(self, name)))
        for name in ("num_frames", "frame_spacing", "future_steps"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        sync = resolve_sync(self.sync, self.ego_compensation)
        object.__setattr__(self, "sync", sync)
        object.__setattr__(self, "ego_compensation", sync != "none")
        check_representation(self.representation)
        scale = tuple(float(v) for v in self.input_voxel_scale)
        object.__setattr__(self, "input_voxel_scale", scale)
        input_grid(self.grid, scale)  # fails early on a scale no adapter can map
        if int(self.max_points) < 0:
            raise ValueError(f"max_points must be >= 0, got {self.max_points}")

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any] | None = None, **overrides: Any) -> ClipSettings:
        """The settings of ``cfg`` (a mapping such as the data config; keys that are not fields
        are ignored, missing ones take the defaults), then ``overrides`` (fields only)."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(overrides) - names)
        if unknown:
            raise ValueError(f"clip settings: unknown field(s) {unknown}; expected {sorted(names)}")
        given = {k: v for k, v in dict(cfg or {}).items() if k in names}
        return cls(**{**given, **overrides})

    def replace(self, **changes: Any) -> ClipSettings:
        """A copy with ``changes`` (fields only; an unknown name is refused by name)."""
        if not changes:
            return self
        base = dataclasses.asdict(self) | {"grid": self.grid, "icp": self.icp}
        if "sync" in changes and "ego_compensation" not in changes:
            base["ego_compensation"] = True  # a new sync mode is not undone by the old flag
        return type(self).from_config(base, **changes)

    def cache_fields(self) -> dict:
        """What these settings contribute to a cache's config (``cache_index.build_config``)
        and what a run expects to find there (``load_cache``)."""
        return {
            "grid": self.grid.to_dict(),
            "num_frames": self.num_frames,
            "frame_spacing": self.frame_spacing,
            "future_steps": self.future_steps,
            "ego_compensation": self.ego_compensation,
            **self.config_extra(),
        }

    @property
    def shape(self) -> tuple[int, int, int, int]:
        """Target layout T, Z, H, W (the target grid; the input too at the default scale)."""
        return (self.num_frames, self.grid.Z, self.grid.H, self.grid.W)

    @property
    def input_grid(self) -> Grid:
        return input_grid(self.grid, self.input_voxel_scale)

    @property
    def input_shape(self) -> tuple[int, int, int, int]:
        """Input occupancy layout T, Z, H, W on the input grid."""
        g = self.input_grid
        return (self.num_frames, g.Z, g.H, g.W)

    @property
    def points(self) -> bool:
        """Whether clips store the points of each frame (the point encoders read them)."""
        return self.representation in POINT_REPRESENTATIONS

    def config_extra(self) -> dict:
        """Cache-config fields beyond the original ones; empty at the defaults so that caches
        built before these settings existed keep their fingerprint."""
        extra: dict = {}
        if self.sync == "icp":
            extra["sync"] = "icp"
            extra["icp"] = self.icp.to_dict()
        if self.input_voxel_scale != (1.0, 1.0, 1.0):
            extra["input_grid"] = self.input_grid.to_dict()
        if self.points:
            extra["points"] = {"max_points": int(self.max_points)}
        if not self.strict_categories:
            extra["unknown_categories"] = "others"
        return extra


DEFAULT_CLIP = ClipSettings()


class ClipBuilder:
    """Builds the cache arrays of one clip from a reader; times its phases in ``timings`` (s)."""

    def __init__(self, reader: NuScenesReader, settings: ClipSettings) -> None:
        self.reader = reader
        self.settings = settings
        # read_sweeps includes the synchronisation (ICP), occupancy the point arrays.
        self.timings = {"read_sweeps": 0.0, "boxes": 0.0, "occupancy": 0.0, "targets": 0.0}
        self._boxes: dict[str, dict[str, np.ndarray]] = {}

    def _boxes_at(self, sd: dict) -> dict[str, np.ndarray]:
        # The two clips of a pair share 20 of their 21 box steps: remember them per sweep.
        boxes = self._boxes.get(sd["token"])
        if boxes is None:
            if len(self._boxes) > 64:
                self._boxes.clear()
            boxes = self._boxes[sd["token"]] = self.reader.boxes_at(sd)
        return boxes

    def build(self, sweeps: list[dict], s: int, instance_ids: dict[str, int]) -> dict:
        """Cache arrays of the clip at sweep index ``s`` of ``sweeps`` (see ``cache``).

        ``instance_ids`` maps instance tokens to scene-global ids (>= 1).
        """
        st, r, g = self.settings, self.reader, self.settings.grid
        current = sweeps[s]
        t0 = time.perf_counter()
        frame_sweeps = [sweeps[s - st.frame_spacing * k] for k in range(st.num_frames - 1, -1, -1)]
        frames, _ = synchronised_frames(r, frame_sweeps, st.sync, st.icp, EGO_SQUARE)
        # The current frame's points (last) are also the target points: same close filter.
        points = frames[-1]
        pose = r.sensor_to_global(current)
        t1 = time.perf_counter()
        now = self._boxes_at(current)
        tokens = list(now)
        boxes = np.full((len(tokens), st.future_steps + 1, 10), np.nan)
        for j in range(st.future_steps + 1):
            at = now if j == 0 else self._boxes_at(sweeps[s + j])
            for k, tok in enumerate(tokens):
                box = at.get(tok)
                if box is not None:
                    boxes[k, j] = box
        boxes = transform_boxes(np.linalg.inv(pose), boxes)
        categories = np.array([r.instance_class(tok) for tok in tokens], dtype=np.int64)
        t2 = time.perf_counter()
        in_grid = st.input_grid
        occ = np.stack([occupancy(p, in_grid) for p in frames])
        occ_idx = np.flatnonzero(occ).astype(np.uint32)
        extra = self._points(frames) if st.points else {}
        if in_grid is not g:
            extra["input_shape"] = np.array(st.input_shape, dtype=np.int64)
        t3 = time.perf_counter()
        sparse = compute_sparse_targets(points, boxes, categories, g, st.future_steps)
        # Box index + 1 -> scene-global id, so the two clips of a pair share ids.
        lut = np.array([0] + [instance_ids[tok] for tok in tokens], dtype=np.int32)
        t4 = time.perf_counter()
        self.timings["read_sweeps"] += t1 - t0
        self.timings["boxes"] += t2 - t1
        self.timings["occupancy"] += t3 - t2
        self.timings["targets"] += t4 - t3
        return {
            "occ": occ_idx,
            "cells": sparse["cells"].astype(np.int32),
            "cat": sparse["cat"].astype(np.float32),
            "instance": lut[sparse["instance"]],
            "state": sparse["state"].astype(np.uint8),
            "disp": sparse["disp"].astype(np.float32),
            "valid": sparse["valid"].astype(bool),
            "sensor_to_global": np.asarray(pose, dtype=np.float64),
            "timestamp": np.array(int(current["timestamp"]), dtype=np.int64),
            "shape": np.array(st.shape, dtype=np.int64),
            **extra,
        }

    def _points(self, frames: list[np.ndarray]) -> dict[str, np.ndarray]:
        """The in-crop points of each frame, capped and quantised (``representation``)."""
        st = self.settings
        kept = [cap_points(p[st.grid.crop_mask(p)], st.max_points) for p in frames]
        xyz, intensity = quantise_points(np.concatenate(kept), st.grid)
        counts = np.array([len(p) for p in kept], dtype=np.int32)
        return {"points_xyz": xyz, "points_intensity": intensity, "points_count": counts}


def scene_instance_ids(reader: NuScenesReader, scene: dict) -> dict[str, int]:
    """Scene-global instance ids: 1 + order of first annotation over the scene's keyframes."""
    ids: dict[str, int] = {}
    token = scene["first_sample_token"]
    while token:
        sample = reader.get("sample", token)
        for ann in reader.sample_annotations(token):
            ids.setdefault(ann["instance_token"], len(ids) + 1)
        token = sample["next"]
    return ids


def clip_indices(
    sweeps: list[dict], history: int, future_steps: int, stride: int, pair: bool
) -> list[int]:
    """Sweep indices of the current sweeps of a scene's clips.

    The release's walk: every ``stride``-th keyframe counted from the scene's first keyframe
    (0, 2, 4, ... for ``stride`` 2), kept when it has ``history`` sweeps back (including the
    current) and ``future_steps`` forward (``future_steps + 1`` for a pair, whose second clip
    is one sweep later). Keyframes without enough sweeps are skipped, not replaced by the next
    one, so the stride's phase never shifts.
    """
    n = len(sweeps)
    need = future_steps + (1 if pair else 0)
    keys = [i for i, sd in enumerate(sweeps) if sd.get("is_key_frame", False)]
    return [i for i in keys[::stride] if i >= history - 1 and i + need <= n - 1]


def clip_id(scene_name: str, index: int) -> str:
    return f"{scene_name}_{index:04d}"
