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

import logging
import multiprocessing as mp
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from motionnet_pl.config.schema import memory_refusal
from motionnet_pl.data import cache
from motionnet_pl.data.cache import CacheError
from motionnet_pl.data.cache_index import (
    CACHE_FORMAT,
    _check_or_write_config,
    _input_shape,
    _required_keys,
    build_config,
)
from motionnet_pl.data.clips import (
    ClipBuilder,
    ClipSettings,
    clip_id,
    clip_indices,
    scene_instance_ids,
)
from motionnet_pl.data.nuscenes import (
    NuScenesCategoryError,
    NuScenesFormatError,
    NuScenesReader,
    NuScenesValueError,
    PointCloudError,
)
from motionnet_pl.data.splits import resolve_splits
from motionnet_pl.errors import ConfigError
from motionnet_pl.utils.locks import file_lock
from motionnet_pl.utils.moved import moved_names

log = logging.getLogger(__name__)


LOCK_NAME = ".preprocess.lock"  # in the cache folder: one builder at a time


# Errors a bad scene or clip raises (format, point cloud, category, cache); other exceptions are
# bugs and always propagate.
DATA_ERRORS = (ValueError, OSError, KeyError, EOFError)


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


def preprocess(
    root: str | Path,
    out: str | Path,
    settings: ClipSettings | None = None,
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
    **clip_fields: Any,
) -> dict:
    """Build (or complete) the clip cache of a nuScenes-format dataset; returns the manifest.

    ``root`` is the dataset root, ``out`` the cache directory, ``settings`` what a clip is
    (``ClipSettings``; None: the defaults). ``clip_fields`` (``grid=...``, ``num_frames=...``:
    any ``ClipSettings`` field) change single settings of it, the keyword form of scripts and
    tests. ``splits`` maps split -> scene names; without it ``split`` names one
    (``SPLIT_CHOICES``; "auto": ``root/splits.json`` if present, else the authors' split),
    resolved to names here and recorded in the cache config. Listed scenes that the dataset
    lacks are reported once per split in ``skipped``. Keyframe strides are in keyframes
    (1 = 2 Hz), ``history_*`` in sweeps including the current one.
    ``on_error="skip"`` records a bad scene or clip in ``skipped`` with its reason; ``"raise"``
    lets the error propagate. A cache built with another config is refused (``CacheError``).

    One process at a time builds a cache: a second one waits for the first (``utils.locks``),
    then finds its clips and reuses them. A cache that is already complete is only read (it
    can sit on a read-only mount). A run that leaves no clip at all raises ``CacheError``
    naming why the clips were skipped, and writes no manifest.
    """
    if on_error not in ("skip", "raise"):
        raise ValueError(f"on_error must be 'skip' or 'raise', got {on_error!r}")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if settings is not None and not isinstance(settings, ClipSettings):
        raise TypeError(
            f"preprocess: settings must be a ClipSettings, got {type(settings).__name__} "
            "(pass a grid as grid=...)"
        )
    settings = (settings or ClipSettings()).replace(**clip_fields)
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


# Names that lived here before the redesign (one release, with a DeprecationWarning).
__getattr__ = moved_names(__name__)
