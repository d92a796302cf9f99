"""One clip <-> one ``.npz`` file (sparse form), written atomically and read back validated.

A clip file holds the keys of ARCHITECTURE.md "Clips and the cache":

    occ               uint32  [M]         flat indices into the [T, Z, H, W] input, oldest first
    cells             int32   [C]         flat ``h * W + w`` of the current sweep's non-empty cells
    cat               float32 [C, 5]      soft class vector per cell
    instance          int32   [C]         scene-global instance id (0 = none)
    state             uint8   [C]         0 static, 1 moving
    disp              float32 [C, F, 2]   absolute displacement (metres) to each future step
    valid             bool    [C, F]
    sensor_to_global  float64 [4, 4]      pose of the current sweep's sensor
    timestamp         int64   []          microseconds
    shape             int64   [4]         T, Z, H, W

Also the JSON helpers of the cache directory (manifest, config) and the config fingerprint.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import zipfile
from pathlib import Path

import numpy as np

from motionnet_pl.data.classes import NUM_CLASSES

TEMP_PREFIX = ".tmp-"
MANIFEST_NAME = "manifest.json"
CONFIG_NAME = "cache_config.json"

# key -> (dtype, shape with symbols: "M" occupied voxels, "C" cells, "F" future steps).
CLIP_SCHEMA: dict[str, tuple[np.dtype, tuple]] = {
    "occ": (np.dtype(np.uint32), ("M",)),
    "cells": (np.dtype(np.int32), ("C",)),
    "cat": (np.dtype(np.float32), ("C", NUM_CLASSES)),
    "instance": (np.dtype(np.int32), ("C",)),
    "state": (np.dtype(np.uint8), ("C",)),
    "disp": (np.dtype(np.float32), ("C", "F", 2)),
    "valid": (np.dtype(np.bool_), ("C", "F")),
    "sensor_to_global": (np.dtype(np.float64), (4, 4)),
    "timestamp": (np.dtype(np.int64), ()),
    "shape": (np.dtype(np.int64), (4,)),
}


class CacheError(ValueError):
    """A cache file or directory that is missing, corrupt or does not match its config."""


def clip_path(cache_dir: str | Path, split: str, clip_id: str) -> Path:
    """``<cache>/<split>/<scene name>/<clip id>.npz``; the clip id is ``<scene>_<index:04d>``."""
    scene = clip_id.rsplit("_", 1)[0]
    return Path(cache_dir) / split / scene / f"{clip_id}.npz"


def _fsync_dir(directory: Path) -> None:
    # Makes the rename itself durable; not every platform can open a directory.
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _atomic_write(path: Path, write) -> None:
    """Call ``write(file)`` on a temp file next to ``path``, fsync, then ``os.replace`` it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=TEMP_PREFIX + path.name + ".", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)


def write_clip(path: str | Path, clip: dict[str, np.ndarray]) -> None:
    """Write one clip (the keys of ``CLIP_SCHEMA``, exact dtypes) atomically to ``path``."""
    path = Path(path)
    missing = sorted(set(CLIP_SCHEMA) - set(clip))
    if missing:
        raise CacheError(f"{path}: clip to write lacks the keys {missing}")
    arrays = {}
    for key, (dtype, _) in CLIP_SCHEMA.items():
        value = np.asarray(clip[key])
        if value.dtype != dtype:
            raise CacheError(f"{path}: field {key!r} has dtype {value.dtype}, expected {dtype}")
        arrays[key] = value
    _atomic_write(path, lambda f: np.savez_compressed(f, **arrays))


def _check_shapes(path: Path, arrays: dict[str, np.ndarray], future_steps: int | None) -> None:
    sizes: dict[str, int] = {} if future_steps is None else {"F": int(future_steps)}
    for key, (dtype, spec) in CLIP_SCHEMA.items():
        a = arrays[key]
        if a.dtype != dtype:
            raise CacheError(f"{path}: field {key!r} has dtype {a.dtype}, expected {dtype}")
        if a.ndim != len(spec):
            raise CacheError(
                f"{path}: field {key!r} has shape {a.shape}, expected {len(spec)} axes {spec}"
            )
        for axis, (n, want) in enumerate(zip(a.shape, spec, strict=True)):
            if isinstance(want, str):
                want = sizes.setdefault(want, n)
            if n != want:
                raise CacheError(
                    f"{path}: field {key!r} has shape {a.shape}, expected {spec} with "
                    f"{', '.join(f'{k}={v}' for k, v in sizes.items())} (axis {axis} is {n})"
                )


def _check_ranges(path: Path, arrays: dict[str, np.ndarray], shape: tuple[int, ...] | None):
    stored = tuple(int(v) for v in arrays["shape"])
    if min(stored) <= 0:
        raise CacheError(f"{path}: field 'shape' is {stored}, expected 4 positive sizes T, Z, H, W")
    if shape is not None and stored != tuple(int(v) for v in shape):
        raise CacheError(f"{path}: field 'shape' is {stored}, expected {tuple(shape)} (T, Z, H, W)")
    t, z, h, w = stored
    occ, cells = arrays["occ"], arrays["cells"]
    if occ.size and int(occ.max()) >= t * z * h * w:
        raise CacheError(
            f"{path}: field 'occ' has index {int(occ.max())}, expected < T*Z*H*W = {t * z * h * w}"
        )
    if cells.size and (int(cells.min()) < 0 or int(cells.max()) >= h * w):
        raise CacheError(
            f"{path}: field 'cells' has indices in [{int(cells.min())}, {int(cells.max())}], "
            f"expected [0, H*W = {h * w})"
        )
    if cells.size and np.any(np.diff(cells) <= 0):
        raise CacheError(f"{path}: field 'cells' is not strictly increasing (duplicate cells)")
    if arrays["state"].size and int(arrays["state"].max()) > 1:
        raise CacheError(
            f"{path}: field 'state' has value {int(arrays['state'].max())}, expected 0/1"
        )
    if arrays["instance"].size and int(arrays["instance"].min()) < 0:
        raise CacheError(f"{path}: field 'instance' has negative ids, expected >= 0")
    for key in ("cat", "disp", "sensor_to_global"):
        if not np.all(np.isfinite(arrays[key])):
            raise CacheError(f"{path}: field {key!r} has non-finite values, expected finite")


def read_clip(
    path: str | Path, shape: tuple[int, ...] | None = None, future_steps: int | None = None
) -> dict[str, np.ndarray]:
    """Read and validate one clip file; ``shape`` (T, Z, H, W) and ``future_steps`` from the
    manifest, when given, must match. Raises ``CacheError`` naming the file (and the field)."""
    path = Path(path)
    if not path.is_file():
        raise CacheError(f"{path}: cache file is missing")
    try:
        with np.load(path, allow_pickle=False) as npz:
            # Reading every member here surfaces truncation and CRC errors now, not later.
            arrays = {key: npz[key] for key in npz.files}
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError) as e:
        raise CacheError(f"{path}: corrupt or truncated cache file ({e})") from e
    missing = sorted(set(CLIP_SCHEMA) - set(arrays))
    if missing:
        raise CacheError(f"{path}: fields {missing} are missing, expected {sorted(CLIP_SCHEMA)}")
    _check_shapes(path, arrays, future_steps)
    _check_ranges(path, arrays, shape)
    return {key: arrays[key] for key in CLIP_SCHEMA}


def is_valid_clip(
    path: str | Path, shape: tuple[int, ...] | None = None, future_steps: int | None = None
) -> bool:
    """True when ``path`` exists and reads back valid (the resumability check)."""
    try:
        read_clip(path, shape, future_steps)
    except CacheError:
        return False
    return True


def remove_temp_files(cache_dir: str | Path) -> int:
    """Delete the temp files a killed writer left under ``cache_dir``; returns how many."""
    count = 0
    for p in Path(cache_dir).rglob(TEMP_PREFIX + "*"):
        if p.is_file():
            p.unlink(missing_ok=True)
            count += 1
    return count


def canonical_json(obj) -> str:
    """JSON with sorted keys and no whitespace: the form the fingerprint hashes."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)


def fingerprint(config: dict) -> str:
    """sha256 hex digest of the canonical JSON of a cache config."""
    return hashlib.sha256(canonical_json(config).encode()).hexdigest()


def write_json(path: str | Path, obj) -> None:
    """Write ``obj`` as indented JSON, atomically."""
    data = (json.dumps(obj, indent=1, sort_keys=False) + "\n").encode()
    _atomic_write(Path(path), lambda f: f.write(data))


def read_json(path: str | Path):
    """Parse a JSON file; ``CacheError`` naming the file when it is missing or malformed."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError as e:
        raise CacheError(f"{path}: file is missing") from e
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CacheError(f"{path}: not valid JSON ({e})") from e


def write_manifest(cache_dir: str | Path, manifest: dict) -> None:
    write_json(Path(cache_dir) / MANIFEST_NAME, manifest)


def read_manifest(cache_dir: str | Path) -> dict:
    manifest = read_json(Path(cache_dir) / MANIFEST_NAME)
    for key in ("config", "fingerprint", "splits"):
        if key not in manifest:
            raise CacheError(f"{Path(cache_dir) / MANIFEST_NAME}: field {key!r} is missing")
    return manifest


def config_differences(have: dict, want: dict, prefix: str = "") -> list[str]:
    """Human-readable ``name=have, requested want`` for every differing (nested) config field."""
    out = []
    for key in sorted(set(have) | set(want)):
        a, b = have.get(key, "<unset>"), want.get(key, "<unset>")
        if isinstance(a, dict) and isinstance(b, dict):
            out += config_differences(a, b, f"{prefix}{key}.")
        elif a != b:
            out.append(f"{prefix}{key}={json.dumps(a)}, requested {json.dumps(b)}")
    return out
