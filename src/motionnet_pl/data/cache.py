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

and, where the clip's settings need them (``OPTIONAL_SCHEMA``):

    input_shape       int64   [4]         T, Z, H, W of the input grid (then ``occ`` indexes it)
    points_xyz        uint16  [P, 3]      in-crop points of all frames, oldest first, quantised
    points_intensity  float16 [P]
    points_count      int32   [T]         points per frame

Also the JSON helpers of the cache directory (manifest, config) and the config fingerprint.
"""

from __future__ import annotations

import errno
import hashlib
import io
import json
import os
import re
import tempfile
import zipfile
from pathlib import Path

import numpy as np

from motionnet_pl.data.classes import NUM_CLASSES
from motionnet_pl.errors import UserError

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
# Written only by the settings that need them (representation.py): another input grid, points.
OPTIONAL_SCHEMA: dict[str, tuple[np.dtype, tuple]] = {
    "input_shape": (np.dtype(np.int64), (4,)),
    "points_xyz": (np.dtype(np.uint16), ("P", 3)),
    "points_intensity": (np.dtype(np.float16), ("P",)),
    "points_count": (np.dtype(np.int32), ("T",)),
}
POINT_KEYS = ("points_xyz", "points_intensity", "points_count")


class CacheError(UserError, ValueError):
    """A cache file or directory that is missing, corrupt or does not match its config."""


def is_uri(path: str | Path) -> bool:
    """True for an fsspec URL (``file:///...``, ``memory://...``, ``s3://...``); a ``Path`` or
    a plain path string is local."""
    return isinstance(path, str) and re.match(r"^[A-Za-z][A-Za-z0-9+.-]*://", path) is not None


def join(base: str | Path, *parts: str) -> str | Path:
    """``base / parts``: a ``Path`` for a local base, a ``/``-joined URL for a URI."""
    if is_uri(base):
        return "/".join([str(base).rstrip("/"), *parts])
    return Path(base).joinpath(*parts)


def _is_file(path: str | Path) -> bool:
    if not is_uri(path):
        return Path(path).is_file()
    import fsspec

    fs, inner = fsspec.core.url_to_fs(path)
    return fs.isfile(inner)


def _open(path: str | Path, mode: str = "rb"):
    """A local file, or the file an fsspec URI names (reading only: the cache is written on a
    local disk and copied to object storage as it is)."""
    if not is_uri(path):
        return open(path, mode)  # noqa: SIM115 (the caller closes it)
    import fsspec

    return fsspec.open(path, mode).open()


def check_name(name: object, what: str) -> str:
    """``name`` when it is a plain file name (one path component), else ``CacheError``.

    Split, scene and clip names become folders and files under the cache: an absolute path,
    ``..``, a separator or a NUL byte would put them outside it (or nowhere), so such a name is
    refused, naming ``what`` and the name.
    """
    if (
        not isinstance(name, str)
        or name in ("", ".", "..")
        or "/" in name
        or "\\" in name
        or "\0" in name
    ):
        raise CacheError(
            f"{what} {name!r} is not a plain file name (no '/', '\\', NUL, '.' or '..'): "
            "it would be read or written outside the cache"
        )
    return name


def clip_path(cache_dir: str | Path, split: str, clip_id: str) -> str | Path:
    """``<cache>/<split>/<scene name>/<clip id>.npz``; the clip id is ``<scene>_<index:04d>``.
    A ``Path`` for a local cache, a URL for a cache given as an fsspec URI. A split or clip id
    that is not a plain name (``check_name``) is refused: the path stays inside the cache."""
    check_name(split, "split name")
    check_name(clip_id, "clip id")
    scene = check_name(clip_id.rsplit("_", 1)[0], "scene name of clip id")
    return join(cache_dir, split, scene, f"{clip_id}.npz")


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


class CacheWriteError(CacheError):
    """The storage refused a write (disk full, quota, read-only, permission): not a bad clip,
    so preprocessing stops instead of skipping; finished files stay and a rerun resumes."""


# errno -> what the user should do about it.
_STORAGE_ERRNOS = {
    errno.ENOSPC: "no space left on the device: free space or write elsewhere",
    errno.EDQUOT: "disk quota exceeded: free space or write elsewhere",
    errno.EROFS: "read-only file system: write elsewhere",
    errno.EACCES: "permission denied: fix the folder's permissions or write elsewhere",
    errno.EPERM: "operation not permitted: fix the folder's permissions or write elsewhere",
}


def _atomic_write(path: Path, write) -> None:
    """Call ``write(file)`` on a temp file next to ``path``, fsync, then ``os.replace`` it.

    A storage error (``_STORAGE_ERRNOS``) becomes ``CacheWriteError`` naming ``path``; the
    temp file is removed and ``path`` keeps its previous content.
    """
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        # The writer's pid in the name: remove_temp_files leaves a live writer's files alone.
        prefix = f"{TEMP_PREFIX}{path.name}.{os.getpid()}."
        fd, tmp = tempfile.mkstemp(prefix=prefix, dir=path.parent)
        try:
            # mkstemp makes 0600 files; a cache shared by a team follows the umask instead.
            os.fchmod(fd, 0o666 & ~current_umask())
            with os.fdopen(fd, "wb") as f:
                write(f)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    except OSError as e:
        if e.errno not in _STORAGE_ERRNOS:
            raise
        raise CacheWriteError(
            f"{path}: cannot write ({_STORAGE_ERRNOS[e.errno]}; {e.strerror or e}); "
            "files already written are kept and a rerun resumes"
        ) from e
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
    for key, (dtype, _) in OPTIONAL_SCHEMA.items():
        if key in clip:
            value = np.asarray(clip[key])
            if value.dtype != dtype:
                raise CacheError(f"{path}: field {key!r} has dtype {value.dtype}, expected {dtype}")
            arrays[key] = value
    _atomic_write(path, lambda f: np.savez_compressed(f, **arrays))


def _check_shapes(path: Path, arrays: dict[str, np.ndarray], future_steps: int | None) -> None:
    sizes: dict[str, int] = {} if future_steps is None else {"F": int(future_steps)}
    optional = {k: v for k, v in OPTIONAL_SCHEMA.items() if k in arrays}
    for key, (dtype, spec) in {**CLIP_SCHEMA, **optional}.items():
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
    n_in = t * z * h * w
    if "input_shape" in arrays:
        n_in = int(np.prod(arrays["input_shape"]))
        if int(arrays["input_shape"][0]) != t or min(arrays["input_shape"]) <= 0:
            raise CacheError(
                f"{path}: field 'input_shape' is {arrays['input_shape'].tolist()}, expected 4 "
                f"positive sizes T={t}, Z, H, W"
            )
    if occ.size and int(occ.max()) >= n_in:
        raise CacheError(
            f"{path}: field 'occ' has index {int(occ.max())}, expected < T*Z*H*W = {n_in}"
        )
    if "points_count" in arrays:
        counts = arrays["points_count"]
        if len(counts) != t or counts.min() < 0 or int(counts.sum()) != len(arrays["points_xyz"]):
            raise CacheError(
                f"{path}: field 'points_count' is {counts.tolist()}, expected T={t} counts >= 0 "
                f"summing to the {len(arrays['points_xyz'])} rows of 'points_xyz'"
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
    path: str | Path,
    shape: tuple[int, ...] | None = None,
    future_steps: int | None = None,
    input_shape: tuple[int, ...] | None = None,
    require: tuple[str, ...] = (),
    sha256: str | None = None,
) -> dict[str, np.ndarray]:
    """Read and validate one clip file; ``shape`` (T, Z, H, W) and ``future_steps`` from the
    manifest, when given, must match, and so must ``input_shape`` (the input grid's T, Z, H, W);
    the ``OPTIONAL_SCHEMA`` keys in ``require`` must be present; ``sha256`` (the manifest's
    hash of the file) must match the file's bytes. Raises ``CacheError`` naming the file (and
    the field)."""
    path = path if is_uri(path) else Path(path)
    if not _is_file(path):
        raise CacheError(f"{path}: cache file is missing")
    try:
        with _open(path) as f:
            data = f.read()
    except OSError as e:
        raise CacheError(f"{path}: cache file cannot be read ({e})") from e
    buffer = io.BytesIO(data)
    try:
        with np.load(buffer, allow_pickle=False) as npz:
            # Reading every member here surfaces truncation and CRC errors now, not later.
            arrays = {key: npz[key] for key in npz.files}
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError) as e:
        raise CacheError(f"{path}: corrupt or truncated cache file ({e})") from e
    missing = sorted(set(CLIP_SCHEMA) - set(arrays))
    if missing:
        raise CacheError(f"{path}: fields {missing} are missing, expected {sorted(CLIP_SCHEMA)}")
    absent = sorted(set(require) - set(arrays))
    if absent:
        raise CacheError(f"{path}: fields {absent} are missing (the cache's settings need them)")
    if "points_xyz" in arrays and "points_count" not in arrays:
        raise CacheError(f"{path}: field 'points_count' is missing (it has 'points_xyz')")
    _check_shapes(path, arrays, future_steps)
    _check_ranges(path, arrays, shape)
    if input_shape is not None:
        have = tuple(int(v) for v in arrays.get("input_shape", arrays["shape"]))
        if have != tuple(int(v) for v in input_shape):
            raise CacheError(
                f"{path}: field 'input_shape' is {have}, expected {tuple(input_shape)} (T, Z, H, W)"
            )
    # Last, so that a malformed file gets the more specific message above.
    if sha256 is not None and hashlib.sha256(data).hexdigest() != sha256:
        raise CacheError(
            f"{path}: cache file was changed after the manifest was written (sha256 differs "
            "from the manifest's); rebuild it with `motionnet-data preprocess`"
        )
    keys = list(CLIP_SCHEMA) + [k for k in OPTIONAL_SCHEMA if k in arrays]
    return {key: arrays[key] for key in keys}


def file_sha256(path: str | Path) -> str:
    """Hex sha256 of a cache file's bytes (the manifest keeps one per clip)."""
    path = path if is_uri(path) else Path(path)
    with _open(path) as f:
        return hashlib.sha256(f.read()).hexdigest()


def is_valid_clip(
    path: str | Path,
    shape: tuple[int, ...] | None = None,
    future_steps: int | None = None,
    input_shape: tuple[int, ...] | None = None,
    require: tuple[str, ...] = (),
) -> bool:
    """True when ``path`` exists and reads back valid (the resumability check)."""
    try:
        read_clip(path, shape, future_steps, input_shape, require)
    except CacheError:
        return False
    return True


def current_umask() -> int:
    """The process's umask (read from /proc on Linux, else set and restored at once)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _temp_owner(name: str) -> int | None:
    """The writer pid in a temp file name ``.tmp-<name>.<pid>.<random>`` (None: none given)."""
    parts = name[len(TEMP_PREFIX) :].split(".")
    return int(parts[-2]) if len(parts) >= 3 and parts[-2].isdigit() else None


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # another user's process
    return True


def remove_temp_files(cache_dir: str | Path) -> int:
    """Delete the temp files killed writers left under ``cache_dir``; returns how many.

    A temp file is owned by the process named in it: one whose writer is still running (this
    process, or another one writing into the same cache) is kept.
    """
    count = 0
    for p in Path(cache_dir).rglob(TEMP_PREFIX + "*"):
        owner = _temp_owner(p.name)
        if p.is_file() and (owner is None or not _alive(owner)):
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
    """Write ``obj`` as indented JSON, atomically; a file that already holds exactly these
    bytes is left untouched (a finished cache is then never written: read-only mounts work)."""
    path = Path(path)
    data = (json.dumps(obj, indent=1, sort_keys=False) + "\n").encode()
    try:
        if path.is_file() and path.stat().st_size == len(data) and path.read_bytes() == data:
            return
    except OSError:
        pass  # unreadable: write it anew (the write names the file if that fails too)
    _atomic_write(path, lambda f: f.write(data))


def read_json(path: str | Path):
    """Parse a JSON file (a path or an fsspec URI); ``CacheError`` naming the file when it is
    missing or malformed."""
    path = path if is_uri(path) else Path(path)
    try:
        with _open(path, "rb") as f:
            return json.loads(f.read().decode())
    except FileNotFoundError as e:
        raise CacheError(f"{path}: file is missing") from e
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CacheError(f"{path}: not valid JSON ({e})") from e


def write_manifest(cache_dir: str | Path, manifest: dict) -> None:
    write_json(Path(cache_dir) / MANIFEST_NAME, manifest)


def read_manifest(cache_dir: str | Path, verify: bool = False) -> dict:
    """The manifest of a cache (a folder or an fsspec URI); ``verify`` checks its fingerprint."""
    path = join(cache_dir, MANIFEST_NAME)
    manifest = read_json(path)
    for key in ("config", "fingerprint", "splits"):
        if key not in manifest:
            raise CacheError(f"{path}: field {key!r} is missing")
    if verify and fingerprint(manifest["config"]) != manifest["fingerprint"]:
        raise CacheError(f"{path}: fingerprint does not match its config")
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
