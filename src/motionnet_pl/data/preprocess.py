"""Clips, the cache and the manifest: nuScenes-format sweeps -> one sparse ``.npz`` per clip.

A clip is centred on a current LiDAR sweep ``s`` of a scene (ARCHITECTURE.md "Clips and the
cache"): its input is the occupancy of sweeps ``s - spacing * k`` (k = T-1 .. 0, oldest first),
moved into the current sensor frame; its targets come from the current sweep's points and the
boxes at sweeps ``s .. s + future_steps`` in the current sensor frame. Current sweeps are
keyframes (every ``train_keyframe_stride``-th for train, ``eval_keyframe_stride``-th for
val/test) with ``history`` sweeps back (including the current) and ``future_steps`` forward.
A train clip at keyframe ``s`` is paired with the clip at ``s + 1`` (SPEC section 2).

The cache is resumable: a clip file that exists and reads back valid is kept, not recomputed.
"""

from __future__ import annotations

import json
import logging
import multiprocessing as mp
import time
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from motionnet_pl.data import cache
from motionnet_pl.data.bev import occupancy
from motionnet_pl.data.cache import CacheError
from motionnet_pl.data.geometry import transform_boxes
from motionnet_pl.data.grid import Grid
from motionnet_pl.data.nuscenes import (
    NuScenesCategoryError,
    NuScenesFormatError,
    NuScenesReader,
    NuScenesValueError,
    PointCloudError,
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
from motionnet_pl.schema import ConfigError, memory_refusal
from motionnet_pl.utils.locks import file_lock

log = logging.getLogger(__name__)

CACHE_FORMAT = 1
LOCK_NAME = ".preprocess.lock"  # in the cache folder: one builder at a time
SPLIT_NAMES = ("train", "val", "test")
# Errors a bad scene or clip raises (format, point cloud, category, cache); other exceptions are
# bugs and always propagate.
DATA_ERRORS = (ValueError, OSError, KeyError, EOFError)


# data.split: the scene split a cache is built from (README "Paper rows").
#   release: the authors' split, scene indices into v1.0-trainval's scene.json order;
#   devkit:  the package's earlier split, derived from the devkit's official splits by name;
#   root:    <root>/splits.json (the synthetic world writes one);
#   auto:    root/splits.json when present, else release.
SPLIT_CHOICES = ("auto", "release", "devkit", "root")
RELEASE_VERSION = "v1.0-trainval"


def _split_resource(name: str) -> dict:
    text = resources.files("motionnet_pl.data").joinpath(f"splits/{name}.json").read_text()
    return json.loads(text)


def packaged_splits() -> dict[str, list[str]]:
    """The ``devkit`` split of this package (``data/splits/nuscenes.json``): split -> names."""
    doc = _split_resource("nuscenes")
    return {k: list(doc[k]) for k in SPLIT_NAMES}


def release_split_indices() -> dict[str, list[int]]:
    """The authors' split (``data/splits/release.json``): split -> indices into the scene
    records of v1.0-trainval's ``scene.json``, in file order."""
    doc = _split_resource("release")
    return {k: [int(i) for i in doc[k]] for k in SPLIT_NAMES}


def release_splits(reader: NuScenesReader) -> dict[str, list[str]]:
    """The authors' split as scene names of ``reader``'s root (its ``scene.json`` order).

    Raises ``ConfigError`` when the root is not v1.0-trainval or has fewer scenes than the
    split's largest index needs.
    """
    from motionnet_pl.schema import ConfigError

    where = reader.root / reader.version / "scene.json"
    if reader.version != RELEASE_VERSION:
        raise ConfigError(
            f"config data.split=release: the authors' split indexes {RELEASE_VERSION}'s "
            f"scene.json, but {reader.root} holds {reader.version}; use data.split=root or devkit"
        )
    scenes = reader.scenes
    indices = release_split_indices()
    top = max(max(v) for v in indices.values())
    if top >= len(scenes):
        raise ConfigError(
            f"config data.split=release: the split's scene indices go up to {top} but {where} "
            f"has {len(scenes)} scenes (expected the 850 annotated scenes of {RELEASE_VERSION})"
        )
    return {k: [scenes[i]["name"] for i in v] for k, v in indices.items()}


def resolve_splits(
    root: str | Path,
    splits: dict | None,
    split: str = "auto",
    reader: NuScenesReader | None = None,
) -> dict[str, list[str]]:
    """Scene names per split: ``splits`` as given, else by the ``split`` name (see
    ``SPLIT_CHOICES``). ``reader`` (of ``root``) resolves ``release``; ``ConfigError`` for an
    unknown name or a root the split does not fit."""
    from motionnet_pl.schema import ConfigError

    if splits is None:
        if split not in SPLIT_CHOICES:
            raise ConfigError(
                f"config data.split={split}: unknown split; expected one of "
                f"{', '.join(SPLIT_CHOICES)}"
            )
        path = Path(root) / "splits.json"
        if split == "root" and not path.is_file():
            raise ConfigError(
                f"config data.split=root: {path} does not exist; use data.split=release "
                "(the authors' split of nuScenes) or devkit"
            )
        if split in ("root", "auto") and path.is_file():
            doc = cache.read_json(path)
            if not isinstance(doc, dict):
                raise CacheError(f"{path}: expected an object {{split: [scene names]}}")
            splits = {k: v for k, v in doc.items() if k in SPLIT_NAMES}
        elif split == "devkit":
            splits = packaged_splits()
        else:
            splits = release_splits(reader or NuScenesReader(root))
    out = {}
    for name, scenes in splits.items():
        if not isinstance(scenes, list | tuple) or not all(isinstance(s, str) for s in scenes):
            raise ValueError(f"splits[{name!r}] must be a list of scene names, got {scenes!r}")
        out[str(name)] = list(scenes)
    return out


@dataclass(frozen=True)
class ClipSettings:
    """What a clip is: grid, input frames and their spacing (sweeps), future steps (sweeps).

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
        frames, _ = synchronised_frames(r, frame_sweeps, st.sync, st.icp)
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


@dataclass
class _Job:
    root: str
    version: str | None
    settings: ClipSettings
    out: str
    on_error: str
    train_pairs: bool
    strides: dict[str, int]
    history: dict[str, int]


_WORKER: dict = {}


def _worker_init(job: _Job) -> None:
    _WORKER["job"] = job
    _WORKER["reader"] = _reader(job.root, job.version, job.settings)


def _reader(root: str | Path, version: str | None, settings: ClipSettings) -> NuScenesReader:
    return NuScenesReader(root, version, strict_categories=settings.strict_categories)


# Skip kinds, most specific first: the summary counts skipped items by these.
_SKIP_KINDS: tuple[tuple[type[BaseException], str], ...] = (
    (NuScenesValueError, "non-finite or degenerate value"),
    (NuScenesCategoryError, "unknown category"),
    (PointCloudError, "bad point cloud"),
    (CacheError, "bad name or cache file"),
    (NuScenesFormatError, "bad table"),
)
TOO_SHORT = "scene too short"
NOT_IN_DATASET = "split lists scenes not in the dataset"


def _skip(item: str, err: BaseException) -> dict:
    kind = next((k for t, k in _SKIP_KINDS if isinstance(err, t)), type(err).__name__)
    return {"item": item, "reason": f"{type(err).__name__}: {err}", "kind": kind}


def skipped_summary(skipped: list[dict]) -> dict[str, int]:
    """Skipped items per kind (``kind`` of each entry; older manifests: "other")."""
    out: dict[str, int] = {}
    for entry in skipped:
        kind = entry.get("kind", "other")
        out[kind] = out.get(kind, 0) + 1
    return out


def _describe_skips(skipped: list[dict]) -> str:
    """``2 scene too short (e.g. synth-0000: scene too short ...); 1 ...``: per kind, the
    count and its first item."""
    parts = []
    for kind, n in skipped_summary(skipped).items():
        first = next(e for e in skipped if e.get("kind", "other") == kind)
        parts.append(f"{n} {kind} (e.g. {first['item']}: {first['reason']})")
    return "; ".join(parts)


def _process_scene(task: tuple[str, str]) -> dict:
    """Write the clips of one scene (those not already cached); returns its manifest part."""
    split, name = task
    job: _Job = _WORKER["job"]
    reader: NuScenesReader = _WORKER["reader"]
    st = job.settings
    res = {"split": split, "scene": name, "clips": [], "pairs": [], "skipped": []}
    res["sha256"] = {}  # clip id -> hash of its file, so later edits are detected on read
    res.update(written=0, reused=0, timings={})
    pair = split == "train" and job.train_pairs
    history = job.history[split]
    try:
        cache.check_name(name, f"scene name in split {split!r}")
        scene = reader.scene_by_name(name)
        sweeps = reader.lidar_sweeps(scene["token"])
        ids = scene_instance_ids(reader, scene)
    except DATA_ERRORS as e:
        if job.on_error == "raise":
            raise
        res["skipped"].append(_skip(name, e))
        return res
    # The oldest input frame must exist too (frames beyond the history window are allowed).
    history = max(history, st.frame_spacing * (st.num_frames - 1) + 1)
    starts = clip_indices(sweeps, history, st.future_steps, job.strides[split], pair)
    if not starts:
        res["skipped"].append(
            {
                "item": name,
                "reason": f"scene too short for a clip: {len(sweeps)} sweeps, a clip needs "
                f"{history} back (including the current keyframe) and "
                f"{st.future_steps + int(pair)} forward (num_frames {st.num_frames}, "
                f"frame_spacing {st.frame_spacing}, future_steps {st.future_steps})",
                "kind": TOO_SHORT,
            }
        )
        return res
    builder = ClipBuilder(reader, st)
    for s in starts:
        members = [s, s + 1] if pair else [s]
        ok = []
        for m in members:
            cid = clip_id(name, m)
            path = cache.clip_path(job.out, split, cid)
            if cache.is_valid_clip(
                path, st.shape, st.future_steps, _input_shape(st), _required_keys(st)
            ):
                res["reused"] += 1
                ok.append(cid)
                continue
            try:
                cache.write_clip(path, builder.build(sweeps, m, ids))
            except DATA_ERRORS as e:
                # A full or read-only disk is no bad clip: stop, whatever on_error says.
                if job.on_error == "raise" or isinstance(e, cache.CacheWriteError):
                    raise
                res["skipped"].append(_skip(cid, e))
                continue
            res["written"] += 1
            ok.append(cid)
        for cid in ok:
            res["sha256"][cid] = cache.file_sha256(cache.clip_path(job.out, split, cid))
        if ok and ok[0] == clip_id(name, s):
            res["clips"].append(ok[0])
        if pair and len(ok) == 2:
            res["pairs"].append(ok)
    res["timings"] = builder.timings
    return res


def _check_memory(settings: ClipSettings) -> None:
    """Refuse an input grid whose dense occupancy (bool ``[T, Z, H, W]``, built per frame and
    then stacked: twice) exceeds the machine's memory, before anything is read or written."""
    t, z, h, w = settings.input_shape
    refusal = memory_refusal(
        2 * t * z * h * w,
        f"a {h} x {w} x {z} input grid with {t} frames (the dense occupancy of one clip)",
        "use a coarser --voxel (data.grid.voxel_size) or a smaller --grid-crop",
    )
    if refusal:
        raise ConfigError(f"preprocess: {refusal}")


def _input_shape(settings: ClipSettings) -> tuple[int, ...] | None:
    return None if settings.input_voxel_scale == (1.0, 1.0, 1.0) else settings.input_shape


def _required_keys(settings: ClipSettings) -> tuple[str, ...]:
    keys = ("input_shape",) if _input_shape(settings) else ()
    return keys + (cache.POINT_KEYS if settings.points else ())


def build_config(
    root: str | Path,
    version: str,
    settings: ClipSettings,
    split: str,
    splits: dict[str, list[str]],
    train_pairs: bool,
    train_keyframe_stride: int,
    eval_keyframe_stride: int,
    history_train: int,
    history_eval: int,
) -> dict:
    """The cache config (JSON-able): everything that changes what the clip files hold."""
    return {
        "format": CACHE_FORMAT,
        "source_root": str(Path(root).resolve()),
        "version": version,
        "grid": settings.grid.to_dict(),
        "num_frames": settings.num_frames,
        "frame_spacing": settings.frame_spacing,
        "future_steps": settings.future_steps,
        "ego_compensation": settings.ego_compensation,
        "train_pairs": train_pairs,
        "train_keyframe_stride": train_keyframe_stride,
        "eval_keyframe_stride": eval_keyframe_stride,
        "history_train": history_train,
        "history_eval": history_eval,
        "splits_sha256": cache.fingerprint(splits),
        # A named split is recorded; "auto" and given names add no key (older caches keep
        # their fingerprint; the names' hash above covers them all).
        **({"split": split} if split in ("release", "devkit", "root") else {}),
        **settings.config_extra(),
    }


def _mismatch_message(out: Path, have: dict, want: dict) -> str:
    diffs = cache.config_differences(have, want)
    return (
        f"cache at {out} was built with {'; '.join(diffs)}; use another --out or delete it"
        if diffs
        else f"cache at {out} has a config with another fingerprint; use another --out or delete it"
    )


def _check_or_write_config(out: Path, config: dict) -> None:
    path = out / cache.CONFIG_NAME
    want = {"config": config, "fingerprint": cache.fingerprint(config)}
    if path.exists():
        have = cache.read_json(path)
        if not isinstance(have, dict) or have.get("fingerprint") != want["fingerprint"]:
            raise CacheError(_mismatch_message(out, dict(have.get("config", {})), config))
        return
    cache.write_json(path, want)


def preprocess(
    root: str | Path,
    out: str | Path,
    grid: Grid | None = None,
    num_frames: int = 5,
    frame_spacing: int = 4,
    future_steps: int = 20,
    ego_compensation: bool = True,
    splits: dict[str, list[str]] | None = None,
    workers: int = 1,
    progress: bool = True,
    split: str = "auto",
    train_pairs: bool = True,
    train_keyframe_stride: int = 1,
    eval_keyframe_stride: int = 2,
    history_train: int = 30,
    history_eval: int = 25,
    on_error: str = "skip",
    version: str | None = None,
    sync: str | None = None,
    representation: str = "bev",
    input_voxel_scale: tuple[float, float, float] = (1.0, 1.0, 1.0),
    max_points: int = 0,
    strict_categories: bool = True,
) -> dict:
    """Build (or complete) the clip cache of a nuScenes-format dataset; returns the manifest.

    ``root`` is the dataset root, ``out`` the cache directory. ``splits`` maps split -> scene
    names; without it ``split`` names one (``SPLIT_CHOICES``; "auto": ``root/splits.json`` if
    present, else the authors' split), resolved to names here and recorded in the cache
    config. Listed scenes that the dataset lacks are reported once per split in ``skipped``.
    Keyframe strides are in keyframes (1 = 2 Hz), ``history_*`` in sweeps including the
    current one.
    ``on_error="skip"`` records a bad scene or clip in ``skipped`` with its reason; ``"raise"``
    lets the error propagate. A cache built with another config is refused (``CacheError``).
    ``sync``, ``representation``, ``input_voxel_scale``, ``max_points`` and
    ``strict_categories``: see ``ClipSettings``.

    One process at a time builds a cache: a second one waits for the first (``utils.locks``),
    then finds its clips and reuses them. A cache that is already complete is only read (it
    can sit on a read-only mount). A run that leaves no clip at all raises ``CacheError``
    naming why the clips were skipped, and writes no manifest.
    """
    if on_error not in ("skip", "raise"):
        raise ValueError(f"on_error must be 'skip' or 'raise', got {on_error!r}")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    settings = ClipSettings(
        grid or Grid(),
        num_frames,
        frame_spacing,
        future_steps,
        ego_compensation,
        sync=sync,
        representation=representation,
        input_voxel_scale=tuple(input_voxel_scale),
        max_points=max_points,
        strict_categories=strict_categories,
    )
    _check_memory(settings)
    out = Path(out)
    reader = _reader(root, version, settings)
    split_scenes = resolve_splits(root, splits, split, reader)
    for name in split_scenes:
        cache.check_name(name, "split name")
    config = build_config(
        root,
        reader.version,
        settings,
        split if splits is None else "given",
        split_scenes,
        train_pairs,
        train_keyframe_stride,
        eval_keyframe_stride,
        history_train,
        history_eval,
    )
    job = _Job(
        root=str(root),
        version=reader.version,
        settings=settings,
        out=str(out),
        on_error=on_error,
        train_pairs=train_pairs,
        strides={
            s: train_keyframe_stride if s == "train" else eval_keyframe_stride for s in split_scenes
        },
        history={s: history_train if s == "train" else history_eval for s in split_scenes},
    )
    if not out.is_dir():  # (a finished cache may sit on a read-only mount: no mkdir there)
        out.mkdir(parents=True, exist_ok=True)
    with file_lock(out / LOCK_NAME, f"the cache at {out}", optional=True):
        return _build(job, reader, config, split_scenes, workers, progress)


def _build(
    job: _Job,
    reader: NuScenesReader,
    config: dict,
    split_scenes: dict[str, list[str]],
    workers: int,
    progress: bool,
) -> dict:
    """``preprocess`` once the cache's lock is held: the clips, then the manifest."""
    out = Path(job.out)
    _check_or_write_config(out, config)
    cache.remove_temp_files(out)

    known = {s["name"] for s in reader.scenes}
    skipped: list[dict] = []
    tasks: list[tuple[str, str]] = []
    for split, names in split_scenes.items():
        absent = [n for n in names if n not in known]
        if absent:
            skipped.append(
                {
                    "item": f"split {split}",
                    "reason": f"{len(absent)} of {len(names)} listed scenes are not in the "
                    f"dataset: {', '.join(absent[:5])}{', ...' if len(absent) > 5 else ''}",
                    "kind": NOT_IN_DATASET,
                }
            )
        tasks += [(split, n) for n in names if n in known]

    results = _run(tasks, job, reader, workers, progress)

    order = {t: i for i, t in enumerate(tasks)}
    results.sort(key=lambda r: order[(r["split"], r["scene"])])
    manifest_splits = {s: {"clips": [], "pairs": [], "sha256": {}} for s in split_scenes}
    for r in results:
        manifest_splits[r["split"]]["clips"] += r["clips"]
        manifest_splits[r["split"]]["pairs"] += r["pairs"]
        manifest_splits[r["split"]]["sha256"].update(r.get("sha256", {}))
        skipped += r["skipped"]
    counts = {
        s: {
            "scenes": sum(1 for t in tasks if t[0] == s),
            "clips": len(v["clips"]),
            "pairs": len(v["pairs"]),
        }
        for s, v in manifest_splits.items()
    }
    counts["skipped"] = len(skipped)
    if not any(c["clips"] for s, c in counts.items() if s != "skipped"):
        raise CacheError(
            f"no clips for the cache at {out} ({len(tasks)} scenes tried): "
            + (_describe_skips(skipped) if skipped else "no scene is listed in the splits")
        )
    manifest = {
        "format": CACHE_FORMAT,
        "config": config,
        "fingerprint": cache.fingerprint(config),
        "splits": manifest_splits,
        "counts": counts,
        "skipped": skipped,
        "skipped_kinds": skipped_summary(skipped),
    }
    cache.write_manifest(out, manifest)
    written = sum(r["written"] for r in results)
    reused = sum(r["reused"] for r in results)
    kinds = ", ".join(f"{n} {k}" for k, n in manifest["skipped_kinds"].items())
    log.info(
        "cache %s: %d clip files written, %d reused, %d skipped%s",
        out,
        written,
        reused,
        len(skipped),
        f" ({kinds})" if kinds else "",
    )
    return manifest


def _run(tasks: list, job: _Job, reader: NuScenesReader, workers: int, progress: bool) -> list:
    from tqdm.auto import tqdm

    bar = tqdm(total=len(tasks), unit="scene", desc="preprocess", disable=not progress)
    results = []
    try:
        if workers == 1 or len(tasks) <= 1:
            _WORKER["job"], _WORKER["reader"] = job, reader
            try:
                for task in tasks:
                    results.append(_process_scene(task))
                    bar.update()
            finally:
                _WORKER.clear()
        else:
            # spawn: no inherited threads or locks; each worker opens its own reader.
            ctx = mp.get_context("spawn")
            with ctx.Pool(min(workers, len(tasks)), _worker_init, (job,)) as pool:
                for r in pool.imap_unordered(_process_scene, tasks):
                    results.append(r)
                    bar.update()
    finally:
        bar.close()
    return results


def load_cache(out: str | Path, expected_config: dict | None = None) -> dict:
    """The manifest of the cache at ``out``, checked against ``expected_config`` (the fields
    given there must match; a full config means the same fingerprint). ``out`` may be an
    fsspec URI (``file://``, ``s3://``...): such a cache is read in place, never written."""
    if cache.is_uri(out):
        return _check_expected(out, cache.read_manifest(out, verify=True), expected_config)
    out = Path(out)
    if not (out / cache.MANIFEST_NAME).is_file():
        root = "ROOT"
        cfg_path = out / cache.CONFIG_NAME
        if cfg_path.is_file():
            try:
                root = cache.read_json(cfg_path)["config"]["source_root"]
            except (CacheError, KeyError, TypeError):
                pass
        raise CacheError(
            f"no cache at {out}: run `motionnet-data preprocess --root {root} --out {out}`"
        )
    return _check_expected(out, cache.read_manifest(out, verify=True), expected_config)


def _check_expected(out: str | Path, manifest: dict, expected_config: dict | None) -> dict:
    """Refuse a cache whose config differs from ``expected_config`` in a field given there."""
    if expected_config is not None:
        have = manifest["config"]
        diffs = cache.config_differences(
            {k: have.get(k, "<unset>") for k in expected_config}, expected_config
        )
        if diffs:
            raise CacheError(
                f"cache at {out} was built with {'; '.join(diffs)}; use another --out or delete it"
            )
    return manifest
