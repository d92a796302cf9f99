"""Reader for datasets in nuScenes format (the real one or the synthetic world), no devkit needed.

Data model. A dataset root holds ``<root>/<version>/<table>.json`` for the 13 official tables,
each a JSON list of records keyed by ``token``; records point at each other through
``*_token`` fields, and ``prev`` / ``next`` chain records in time ("" at the ends).

- ``scene`` -> ``sample`` (keyframes, 2 Hz, ``scene_token``) -> ``sample_annotation`` (one box
  per annotated ``instance`` per keyframe; ``instance`` -> ``category`` gives the class).
- ``sample_data`` is one file of one sensor at one time: the ``LIDAR_TOP`` sweeps at 20 Hz.
  A keyframe sweep (``is_key_frame``) has its own sample as ``sample_token``; a non-keyframe
  sweep points at the keyframe sample that FOLLOWS it.
- Each ``sample_data`` has a ``calibrated_sensor`` (sensor -> ego) and an ``ego_pose``
  (ego -> global) of its own timestamp. Translations in metres, quaternions w, x, y, z,
  timestamps in microseconds, box sizes w, l, h.
- ``.pcd.bin`` files: headerless little-endian float32 records (x, y, z, intensity, ring),
  coordinates in the LiDAR sensor frame.

Boxes are rows of 10 floats (centre xyz, size wlh, quaternion wxyz), as in ``geometry``.
"""

from __future__ import annotations

import json
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np

from motionnet_pl.data.classes import UnknownCategoryError, category_to_class
from motionnet_pl.data.geometry import slerp, transform_matrix, transform_points
from motionnet_pl.errors import UserError

TABLES: tuple[str, ...] = (
    "attribute",
    "calibrated_sensor",
    "category",
    "ego_pose",
    "instance",
    "log",
    "map",
    "sample",
    "sample_annotation",
    "sample_data",
    "scene",
    "sensor",
    "visibility",
)
LIDAR_CHANNEL = "LIDAR_TOP"
POINT_DIMS = 5  # x, y, z, intensity, ring
_POINT_DTYPE = np.dtype("<f4")
_RECORD_BYTES = POINT_DIMS * _POINT_DTYPE.itemsize

# (table, field, referenced table, may be empty): checked once when the tables are loaded.
_REFERENCES: tuple[tuple[str, str, str, bool], ...] = (
    ("scene", "log_token", "log", False),
    ("scene", "first_sample_token", "sample", False),
    ("scene", "last_sample_token", "sample", False),
    ("sample", "scene_token", "scene", False),
    ("sample", "prev", "sample", True),
    ("sample", "next", "sample", True),
    ("sample_data", "sample_token", "sample", False),
    ("sample_data", "ego_pose_token", "ego_pose", False),
    ("sample_data", "calibrated_sensor_token", "calibrated_sensor", False),
    ("sample_data", "prev", "sample_data", True),
    ("sample_data", "next", "sample_data", True),
    ("calibrated_sensor", "sensor_token", "sensor", False),
    ("sample_annotation", "sample_token", "sample", False),
    ("sample_annotation", "instance_token", "instance", False),
    ("sample_annotation", "prev", "sample_annotation", True),
    ("sample_annotation", "next", "sample_annotation", True),
    ("instance", "category_token", "category", False),
)


class NuScenesFormatError(UserError, ValueError):
    """A dataset that does not follow the nuScenes format; the message names file/table/token."""


class MissingTableError(NuScenesFormatError):
    """A table file is absent from the version folder."""


class DanglingTokenError(NuScenesFormatError):
    """A token field that refers to a record that does not exist."""


class PointCloudError(NuScenesFormatError):
    """A ``.pcd.bin`` file that is missing, truncated, non-finite or empty."""


class NuScenesCategoryError(NuScenesFormatError, UnknownCategoryError):
    """An instance whose category is not an official nuScenes category."""


class NuScenesValueError(NuScenesFormatError):
    """A non-finite or degenerate number: a pose translation or rotation, a box centre, size
    or quaternion. The message names the table, the record's token and the field; the clips
    that need the record are dropped (preprocessing counts them), the rest of the dataset is
    used."""


# Smallest quaternion norm taken as a rotation; below it the quaternion is degenerate (zero).
_MIN_QUAT_NORM = 1e-6
# sample_annotation fields of a box row [10]: (field, columns, expected).
_BOX_FIELDS = (
    ("translation", slice(0, 3), "3 finite floats (metres)"),
    ("size", slice(3, 6), "3 finite sizes > 0 (w, l, h, metres)"),
    ("rotation", slice(6, 10), "a non-zero quaternion of 4 finite floats (w, x, y, z)"),
)


def read_pcd_bin(
    path: str | Path, *, nan_policy: str = "raise", allow_empty: bool = False
) -> tuple[np.ndarray, int]:
    """Points float32 ``[N, 5]`` (x, y, z, intensity, ring) of one ``.pcd.bin`` file.

    Returns the points and the number of non-finite rows dropped (always 0 with
    ``nan_policy="raise"``, which raises on any NaN/inf instead). An empty result raises unless
    ``allow_empty``.
    """
    path = Path(path)
    if nan_policy not in ("raise", "drop"):
        raise ValueError(f"nan_policy must be 'raise' or 'drop', got {nan_policy!r}")
    if not path.is_file():
        raise PointCloudError(f"point cloud file {path} does not exist")
    size = path.stat().st_size
    if size % _RECORD_BYTES:
        raise PointCloudError(
            f"point cloud file {path} is truncated: {size} bytes is not a multiple of "
            f"{_RECORD_BYTES} (records of {POINT_DIMS} float32: x, y, z, intensity, ring)"
        )
    points = np.fromfile(path, dtype=_POINT_DTYPE).reshape(-1, POINT_DIMS).astype(np.float32)
    finite = np.isfinite(points).all(axis=1)
    dropped = int(points.shape[0] - np.count_nonzero(finite))
    if dropped:
        if nan_policy == "raise":
            first = int(np.flatnonzero(~finite)[0])
            raise PointCloudError(
                f"point cloud file {path} has {dropped} rows with NaN/inf values "
                f"(first at row {first}); pass nan_policy='drop' to drop them"
            )
        points = points[finite]
    if points.shape[0] == 0 and not allow_empty:
        raise PointCloudError(
            f"point cloud file {path} holds no (finite) points; pass allow_empty=True to accept"
        )
    return points, dropped


def drop_close(points: np.ndarray, radius: float | None = 1.0) -> np.ndarray:
    """Points ``[N, >=2]`` without those with |x| < radius and |y| < radius (a square).

    ``radius`` None or 0 keeps every point.
    """
    if not radius:
        return points
    close = (np.abs(points[:, 0]) < radius) & (np.abs(points[:, 1]) < radius)
    return points[~close]


class NuScenesReader:
    """Tables, tokens, LiDAR sweep chains, point clouds and boxes of a nuScenes-format dataset.

    ``version`` None picks the only ``v1.0-*`` folder under ``root``, else ``v1.0-trainval``,
    else ``v1.0-mini``. ``nan_policy`` ("raise" or "drop") and ``allow_empty`` apply to every
    point cloud read (see ``read_pcd_bin``); rows dropped are counted per file name in
    ``dropped_nonfinite``. ``strict_categories`` False maps unknown category names to "others".
    """

    def __init__(
        self,
        root: str | Path,
        version: str | None = None,
        *,
        nan_policy: str = "raise",
        allow_empty: bool = False,
        strict_categories: bool = True,
    ) -> None:
        if nan_policy not in ("raise", "drop"):
            raise ValueError(f"nan_policy must be 'raise' or 'drop', got {nan_policy!r}")
        self.root = Path(root)
        self.version = _resolve_version(self.root, version)
        self.nan_policy = nan_policy
        self.allow_empty = allow_empty
        self.strict_categories = strict_categories
        self.dropped_nonfinite: dict[str, int] = {}

        folder = self.root / self.version
        self._tables: dict[str, list[dict]] = {t: _load_table(folder, t) for t in TABLES}
        self._index: dict[str, dict[str, dict]] = {
            t: _index_table(folder / f"{t}.json", recs) for t, recs in self._tables.items()
        }
        _check_references(self._tables, self._index)
        self._build_annotation_index()
        self._scene_by_name = {s.get("name"): s for s in self._tables["scene"]}
        self._sweeps_by_scene: dict[str, list[dict]] | None = None
        self._class_of_instance: dict[str, int] = {}

    # --- tables and tokens --------------------------------------------------------------------

    def get(self, table: str, token: str) -> dict:
        """The record of ``table`` with ``token``."""
        if table not in self._index:
            raise NuScenesFormatError(f"unknown table {table!r}: expected one of {TABLES}")
        try:
            return self._index[table][token]
        except (KeyError, TypeError):
            raise DanglingTokenError(
                f"table {table!r} has no record with token {token!r} "
                f"({self.root / self.version / (table + '.json')})"
            ) from None

    @property
    def scenes(self) -> list[dict]:
        """Scene records, in table order."""
        return self._tables["scene"]

    def scene_by_name(self, name: str) -> dict:
        """The scene record named ``name`` (e.g. ``scene-0061``)."""
        try:
            return self._scene_by_name[name]
        except KeyError:
            known = ", ".join(str(n) for n in list(self._scene_by_name)[:5])
            raise NuScenesFormatError(
                f"no scene named {name!r} in {self.root / self.version}/scene.json "
                f"({len(self._scene_by_name)} scenes: {known}, ...)"
            ) from None

    def sample_annotations(self, sample_token: str) -> list[dict]:
        """Annotation records of one keyframe sample, in table order."""
        rows = self._sample_ann_rows(sample_token)
        return [self._tables["sample_annotation"][i] for i in rows]

    def instance_annotations(self, instance_token: str) -> list[dict]:
        """Annotation records of one instance, in time order."""
        self.get("instance", instance_token)
        rows = self._ann_rows_by_instance.get(instance_token, np.empty(0, np.int64))
        return [self._tables["sample_annotation"][i] for i in rows]

    # --- sweeps and points --------------------------------------------------------------------

    def lidar_sweeps(self, scene_token: str) -> list[dict]:
        """Every ``LIDAR_TOP`` sample_data of the scene (keyframes and sweeps), timestamp order."""
        scene = self.get("scene", scene_token)
        if self._sweeps_by_scene is None:
            self._sweeps_by_scene = self._group_lidar_sweeps()
        sweeps = self._sweeps_by_scene.get(scene_token)
        if not sweeps:
            raise NuScenesFormatError(
                f"scene {scene.get('name')!r} ({scene_token}) has no {LIDAR_CHANNEL} sample_data "
                f"in {self.root / self.version}/sample_data.json"
            )
        return sweeps

    def load_points(self, sd: dict | str) -> np.ndarray:
        """Points float32 ``[N, 5]`` (x, y, z, intensity, ring) of a sweep, in its sensor frame."""
        sd = self._sample_data(sd)
        points, dropped = read_pcd_bin(
            self._data_file(sd), nan_policy=self.nan_policy, allow_empty=self.allow_empty
        )
        if dropped:
            self.dropped_nonfinite[sd["filename"]] = dropped
        return points

    def sensor_to_global(self, sd: dict | str) -> np.ndarray:
        """float64 ``[4, 4]``: sensor frame of the sweep -> global (calibrated_sensor, ego_pose)."""
        sd = self._sample_data(sd)
        cs = self.get("calibrated_sensor", sd["calibrated_sensor_token"])
        pose = self.get("ego_pose", sd["ego_pose_token"])
        return _pose_matrix(pose, "ego_pose") @ _pose_matrix(cs, "calibrated_sensor")

    def points_in_frame(
        self,
        sd: dict | str,
        ref_sd: dict | str,
        compensate: bool = True,
        remove_close: float | None = 1.0,
    ) -> np.ndarray:
        """Points float32 ``[N, 5]`` of sweep ``sd`` in the sensor frame of ``ref_sd``.

        With ``compensate`` the points go sensor -> ego -> global at ``sd``'s own time, then
        through the inverse chain of ``ref_sd`` (SPEC section 1); without it they stay as
        recorded. Then points with |x| < remove_close and |y| < remove_close are dropped
        (None or 0: none).
        """
        sd = self._sample_data(sd)
        ref_sd = self._sample_data(ref_sd)
        points = self.load_points(sd)
        if compensate and sd["token"] != ref_sd["token"]:
            ref_cs = self.get("calibrated_sensor", ref_sd["calibrated_sensor_token"])
            ref_pose = self.get("ego_pose", ref_sd["ego_pose_token"])
            global_to_ref = _pose_matrix(ref_cs, "calibrated_sensor", inverse=True) @ _pose_matrix(
                ref_pose, "ego_pose", inverse=True
            )
            points = transform_points(global_to_ref @ self.sensor_to_global(sd), points)
        return drop_close(points, remove_close)

    # --- boxes and classes --------------------------------------------------------------------

    def boxes_at(self, sd: dict | str) -> dict[str, np.ndarray]:
        """Boxes float64 ``[10]`` (global frame) per instance token at the time of sweep ``sd``.

        SPEC section 2: the instances annotated in the sweep's sample S; those also annotated in
        S.prev are interpolated between the two (linear centre, slerp rotation, time fraction
        clamped to [0, 1], size of S's annotation), the others take S's annotation. Keys are in
        annotation order.
        """
        sd = self._sample_data(sd)
        sample = self.get("sample", sd["sample_token"])
        rows = self._sample_ann_rows(sample["token"])
        self._check_boxes(rows)
        tokens = self._ann_instance[rows]
        boxes = self._ann_box[rows].copy()
        if sample["prev"] and not sd.get("is_key_frame", False) and len(rows):
            prev = self.get("sample", sample["prev"])
            span = sample["timestamp"] - prev["timestamp"]
            if span <= 0:
                raise NuScenesFormatError(
                    f"sample {sample['token']} (timestamp {sample['timestamp']}) is not later "
                    f"than its prev {prev['token']} (timestamp {prev['timestamp']})"
                )
            frac = float(np.clip((sd["timestamp"] - prev["timestamp"]) / span, 0.0, 1.0))
            prev_rows = self._sample_ann_rows(prev["token"])
            prev_row_of = dict(zip(self._ann_instance[prev_rows], prev_rows, strict=True))
            src = np.array([prev_row_of.get(tok, -1) for tok in tokens], dtype=np.int64)
            has_prev = src >= 0
            if frac < 1.0 and has_prev.any():
                self._check_boxes(src[has_prev])
                before = self._ann_box[src[has_prev]]
                after = boxes[has_prev]
                after[:, :3] = (1.0 - frac) * before[:, :3] + frac * after[:, :3]
                after[:, 6:10] = slerp(before[:, 6:10], after[:, 6:10], frac)
                boxes[has_prev] = after
        return dict(zip(tokens.tolist(), boxes, strict=True))

    def instance_class(self, instance_token: str) -> int:
        """MotionNet class (1..4) of an instance, through its category name."""
        cls = self._class_of_instance.get(instance_token)
        if cls is None:
            instance = self.get("instance", instance_token)
            category = self.get("category", instance["category_token"])
            try:
                cls = category_to_class(category["name"], strict=self.strict_categories)
            except UnknownCategoryError as err:
                raise NuScenesCategoryError(
                    f"instance {instance_token} has category {category['name']!r} "
                    f"(category token {category['token']}): {err}; to map it to 'others' set "
                    "data.strict_categories=false (motionnet-data preprocess "
                    "--no-strict-categories, NuScenesReader(strict_categories=False))"
                ) from None
            self._class_of_instance[instance_token] = cls
        return cls

    # --- internals ----------------------------------------------------------------------------

    def _sample_data(self, sd: dict | str) -> dict:
        return self.get("sample_data", sd) if isinstance(sd, str) else sd

    def _data_file(self, sd: dict) -> Path:
        """``root / filename`` of a sample_data record, refused unless ``filename`` is a
        relative path that stays inside the root (no ``..``, not absolute). Symbolic links
        below the root are followed: datasets are often linked in from other disks."""
        name = sd.get("filename")
        parts = PurePosixPath(name).parts if isinstance(name, str) else ()
        if not parts or name.startswith("/") or ".." in parts or "\0" in name:
            raise NuScenesFormatError(
                f"table 'sample_data' record {sd.get('token')}: field 'filename' = {name!r} "
                f"is not a relative path inside the dataset root {self.root} "
                "(absolute paths and '..' are refused)"
            )
        return self.root / name

    def _check_boxes(self, rows: np.ndarray) -> None:
        """Raise ``NuScenesValueError`` naming the first annotation of ``rows`` whose box is
        non-finite or degenerate (see ``_box_faults``)."""
        bad = rows[self._ann_fault[rows] >= 0]
        if len(bad):
            row = int(bad[0])
            name, cols, expected = _BOX_FIELDS[self._ann_fault[row]]
            ann = self._tables["sample_annotation"][row]
            raise NuScenesValueError(
                f"table 'sample_annotation' record {ann['token']}: field {name!r} is "
                f"{self._ann_box[row, cols].tolist()}, expected {expected}"
            )

    def _sample_ann_rows(self, sample_token: str) -> np.ndarray:
        pos = self._sample_pos.get(sample_token)
        if pos is None:
            self.get("sample", sample_token)  # raises naming the token
        return self._ann_order[self._ann_bounds[pos] : self._ann_bounds[pos + 1]]

    def _build_annotation_index(self) -> None:
        """Boxes of all annotations ``[A, 10]`` and their rows grouped per sample / instance."""
        anns = self._tables["sample_annotation"]
        path = self.root / self.version / "sample_annotation.json"
        self._ann_box = _box_array(anns, path)
        self._ann_fault = _box_faults(self._ann_box)
        self._ann_instance = np.array([a["instance_token"] for a in anns], dtype=object)
        samples = self._tables["sample"]
        self._sample_pos = {s["token"]: i for i, s in enumerate(samples)}
        ann_sample = np.array([self._sample_pos[a["sample_token"]] for a in anns], dtype=np.int64)
        # Stable sort keeps table order within a sample: boxes are applied in annotation order.
        self._ann_order = np.argsort(ann_sample, kind="stable")
        self._ann_bounds = np.searchsorted(ann_sample[self._ann_order], np.arange(len(samples) + 1))

        sample_time = np.array([_timestamp(s, "sample") for s in samples], dtype=np.int64)
        instance_pos = {tok: i for i, tok in enumerate(self._index["instance"])}
        ann_inst = np.array([instance_pos[t] for t in self._ann_instance], dtype=np.int64)
        order = np.lexsort((sample_time[ann_sample], ann_inst)) if anns else np.empty(0, np.int64)
        bounds = np.searchsorted(ann_inst[order], np.arange(len(instance_pos) + 1))
        self._ann_rows_by_instance = {
            tok: order[bounds[i] : bounds[i + 1]] for tok, i in instance_pos.items()
        }

    def _group_lidar_sweeps(self) -> dict[str, list[dict]]:
        lidar_sensors = {
            s["token"] for s in self._tables["sensor"] if s.get("channel") == LIDAR_CHANNEL
        }
        lidar_calibs = {
            c["token"]
            for c in self._tables["calibrated_sensor"]
            if c["sensor_token"] in lidar_sensors
        }
        by_scene: dict[str, list[dict]] = {}
        for sd in self._tables["sample_data"]:
            if sd["calibrated_sensor_token"] in lidar_calibs:
                scene = self._index["sample"][sd["sample_token"]]["scene_token"]
                by_scene.setdefault(scene, []).append(sd)
        for sweeps in by_scene.values():
            sweeps.sort(key=lambda sd: _timestamp(sd, "sample_data"))
        return by_scene


def _resolve_version(root: Path, version: str | None) -> str:
    if not root.is_dir():
        raise NuScenesFormatError(f"dataset root {root} does not exist or is not a folder")
    found = sorted(p.name for p in root.iterdir() if p.is_dir() and p.name.startswith("v1.0-"))
    if version is not None:
        if not (root / version).is_dir():
            raise NuScenesFormatError(
                f"version folder {root / version} does not exist (found: {found or 'none'})"
            )
        return version
    if len(found) == 1:
        return found[0]
    for preferred in ("v1.0-trainval", "v1.0-mini"):
        if preferred in found:
            return preferred
    raise NuScenesFormatError(
        f"cannot pick a version folder under {root}: found {found or 'no v1.0-* folder'}; "
        "pass version="
    )


def _load_table(folder: Path, table: str) -> list[dict]:
    path = folder / f"{table}.json"
    if not path.is_file():
        raise MissingTableError(f"table {table!r} is missing: {path} does not exist")
    try:
        with path.open("rb") as f:
            records = json.load(f)
    except json.JSONDecodeError as err:
        raise NuScenesFormatError(
            f"{path} is not valid JSON: {err.msg} at line {err.lineno} column {err.colno} "
            f"(char {err.pos})"
        ) from None
    except UnicodeDecodeError as err:
        raise NuScenesFormatError(f"{path} is not UTF-8 text: {err}") from None
    if not isinstance(records, list):
        raise NuScenesFormatError(
            f"{path} must hold a JSON list of records, got {type(records).__name__}"
        )
    return records


def _index_table(path: Path, records: list[Any]) -> dict[str, dict]:
    try:
        index = {r["token"]: r for r in records}
    except (KeyError, TypeError):
        bad = next(i for i, r in enumerate(records) if not isinstance(r, dict) or "token" not in r)
        raise NuScenesFormatError(
            f"{path}: record {bad} is not an object with a 'token' field"
        ) from None
    if len(index) != len(records):
        seen: set[str] = set()
        dup = next(r["token"] for r in records if r["token"] in seen or seen.add(r["token"]))
        raise NuScenesFormatError(f"{path}: token {dup!r} appears more than once")
    return index


def _check_references(tables: dict[str, list[dict]], index: dict[str, dict[str, dict]]) -> None:
    for table, field, target, nullable in _REFERENCES:
        records = tables[table]
        try:
            refs = [r[field] for r in records]
        except KeyError:
            bad = next(r for r in records if field not in r)
            raise NuScenesFormatError(
                f"table {table!r} record {bad['token']} has no field {field!r}"
            ) from None
        missing = set(refs).difference(index[target])
        if nullable:
            missing.discard("")
        if missing:
            bad = next(r for r in records if r[field] in missing)
            raise DanglingTokenError(
                f"table {table!r} record {bad['token']}: field {field!r} = {bad[field]!r} "
                f"is not a token of table {target!r} ({len(missing)} such references)"
            )


def _timestamp(record: dict, table: str) -> int:
    try:
        return int(record["timestamp"])
    except (KeyError, TypeError, ValueError):
        raise NuScenesFormatError(
            f"table {table!r} record {record.get('token')}: 'timestamp' must be an integer "
            f"(microseconds), got {record.get('timestamp')!r}"
        ) from None


def _pose_matrix(record: dict, table: str, inverse: bool = False) -> np.ndarray:
    """4x4 of a record's ``translation`` (metres) and ``rotation`` (wxyz), or its inverse.

    ``NuScenesFormatError`` for a field of the wrong form, ``NuScenesValueError`` for a
    non-finite translation or a non-finite or zero rotation; both name table, token, field.
    """
    fields = (
        ("translation", 3, "3 finite floats (metres)"),
        ("rotation", 4, "a non-zero quaternion of 4 finite floats (w, x, y, z)"),
    )
    values = []
    for name, size, expected in fields:
        raw = record.get(name)
        where = f"table {table!r} record {record.get('token')}: field {name!r} is {raw!r}"
        try:
            v = np.asarray(raw, dtype=np.float64)
        except (TypeError, ValueError):
            v = np.empty(0)
        if v.shape != (size,):
            raise NuScenesFormatError(f"{where}, expected {expected}")
        if not np.isfinite(v).all() or (size == 4 and np.linalg.norm(v) < _MIN_QUAT_NORM):
            raise NuScenesValueError(f"{where}, expected {expected}")
        values.append(v)
    return transform_matrix(values[0], values[1], inverse=inverse)


def _box_faults(boxes: np.ndarray) -> np.ndarray:
    """int8 ``[A]``: per box row, the index into ``_BOX_FIELDS`` of its first bad field (a
    non-finite value, a size <= 0, a quaternion of norm < ``_MIN_QUAT_NORM``), -1 if none."""
    finite = np.isfinite(boxes)
    bad = np.stack(
        [
            ~finite[:, 0:3].all(axis=1),
            ~finite[:, 3:6].all(axis=1) | ~(boxes[:, 3:6] > 0).all(axis=1),
            ~finite[:, 6:10].all(axis=1)
            | ~(np.linalg.norm(np.nan_to_num(boxes[:, 6:10]), axis=1) >= _MIN_QUAT_NORM),
        ],
        axis=1,
    )
    return np.where(bad.any(axis=1), bad.argmax(axis=1), -1).astype(np.int8)


def _box_array(anns: list[dict], path: Path) -> np.ndarray:
    """float64 ``[A, 10]``: translation, size (wlh), rotation (wxyz) of every annotation."""
    rows = [[*a["translation"], *a["size"], *a["rotation"]] for a in anns]
    lengths = np.fromiter(map(len, rows), dtype=np.int64, count=len(rows))
    if np.any(lengths != 10):
        bad = anns[int(np.flatnonzero(lengths != 10)[0])]
        raise NuScenesFormatError(
            f"{path}: annotation {bad['token']} needs translation (3), size (3) and rotation (4), "
            f"got {bad['translation']!r}, {bad['size']!r}, {bad['rotation']!r}"
        )
    return np.array(rows, dtype=np.float64).reshape(-1, 10)
