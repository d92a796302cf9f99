"""Write simulated scenes as a nuScenes-format dataset (the 13 JSON tables and .pcd.bin sweeps).

Layout under ``root``: ``<version>/*.json``, ``samples/LIDAR_TOP/*.pcd.bin`` (keyframes),
``sweeps/LIDAR_TOP/*.pcd.bin`` (the other sweeps), ``maps/<token>.png`` and ``splits.json``.
Every scene is simulated from its own seed ``(seed, scene index)``, so the output does not
depend on ``workers``.
"""

from __future__ import annotations

import hashlib
import json
import math
import struct
import sys
import time
import zlib
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from motionnet_pl.data.classes import NUSCENES_CATEGORIES
from motionnet_pl.data.geometry import yaw_to_quat
from motionnet_pl.data.nuscenes import TABLES
from motionnet_pl.data.synth.config import AnnotationJitter, WorldConfig
from motionnet_pl.data.synth.lidar import LidarSpec, Prisms, agent_prisms, cast_sweep, static_prisms
from motionnet_pl.data.synth.world import (
    ATTR_CYCLE,
    ATTR_PEDESTRIAN,
    ATTR_VEHICLE,
    DT,
    SWEEPS_PER_KEYFRAME,
    boxes_at,
    simulate_scene,
)

CHANNEL = "LIDAR_TOP"
# LIDAR_TOP in the ego frame, as on the nuScenes cars: x right, y forward (about -90 deg yaw).
LIDAR_TRANSLATION = (0.943713, 0.0, 1.84023)
LIDAR_YAW = math.radians(-89.88)
ANNOTATION_RANGE = 60.0  # m from the sensor: farther objects are not annotated
MOVING_SPEED = 0.2  # m/s: slower counts as stopped / standing
BASE_TIMESTAMP = 1_600_000_000_000_000  # microseconds
SCENE_SPACING_US = 3_600_000_000  # one hour between scene starts

ATTRIBUTES = {
    "vehicle.moving": "Vehicle is moving.",
    "vehicle.stopped": "Vehicle, with a driver, is stationary (e.g. at a light).",
    "vehicle.parked": "Vehicle is stationary with no driver in it.",
    "cycle.with_rider": "There is someone riding the bicycle or motorcycle.",
    "cycle.without_rider": "There is no one on the bicycle or motorcycle.",
    "pedestrian.sitting_lying_down": "The human is sitting or lying down.",
    "pedestrian.standing": "The human is standing.",
    "pedestrian.moving": "The human is moving.",
}
VISIBILITY = (("1", "v0-40"), ("2", "v40-60"), ("3", "v60-80"), ("4", "v80-100"))


def token(*parts) -> str:
    """A deterministic 32-hex token of its parts."""
    return hashlib.md5("/".join(str(p) for p in parts).encode()).hexdigest()


def scene_name(index: int) -> str:
    return f"synth-{index:04d}"


def _png_bytes(img: np.ndarray) -> bytes:
    """A grayscale 8-bit PNG of ``img`` uint8 [H, W]."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        body = kind + data
        return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body))

    h, w = img.shape
    raw = b"".join(b"\x00" + img[r].tobytes() for r in range(h))
    header = struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", header)
        + chunk(b"IDAT", zlib.compress(raw))
        + chunk(b"IEND", b"")
    )


def _attribute(family: int, parked: bool, speed: float) -> list[str]:
    moving = speed > MOVING_SPEED
    if family == ATTR_VEHICLE:
        return ["vehicle.parked" if parked else "vehicle.moving" if moving else "vehicle.stopped"]
    if family == ATTR_CYCLE:
        return ["cycle.without_rider" if parked else "cycle.with_rider"]
    if family == ATTR_PEDESTRIAN:
        return ["pedestrian.moving" if moving else "pedestrian.standing"]
    return []


def _visibility(hits: int, unoccluded: int) -> str:
    frac = hits / unoccluded if unoccluded else 0.0
    return "1" if frac < 0.4 else "2" if frac < 0.6 else "3" if frac < 0.8 else "4"


def jitter_boxes(
    rng: np.random.Generator, boxes: np.ndarray, yaw: np.ndarray, jitter: AnnotationJitter
) -> np.ndarray:
    """Hand-label noise on one instance's keyframe boxes [J, 10] (true yaw [J], rad).

    Centre (xy, z) and yaw get independent per-keyframe noise; the size is the true size times
    one per-instance factor and a small per-keyframe one (see ``AnnotationJitter``).
    """
    out = np.array(boxes, dtype=np.float64, copy=True)
    if not jitter.enabled or len(out) == 0:
        return out
    n = len(out)
    out[:, 0:2] += rng.normal(0.0, jitter.xy, (n, 2))
    out[:, 2] += rng.normal(0.0, jitter.z, n)
    scale = 1.0 + rng.normal(0.0, jitter.instance_size, 3)
    out[:, 3:6] *= scale * (1.0 + rng.normal(0.0, jitter.size, (n, 3)))
    out[:, 6:10] = yaw_to_quat(yaw + np.radians(rng.normal(0.0, jitter.yaw, n)))
    return out


def generate_scene(
    root: str | Path, index: int, seed: int, duration_s: float, world: WorldConfig | None = None
) -> dict:
    """Simulate scene ``index`` and write its sweeps; returns its table rows and counts.

    The scene ends at its last keyframe: ``floor(2 * duration_s) + 1`` keyframes, 10 sweeps apart.
    ``world`` (default ``WorldConfig()``): class mix, terrain, annotation jitter.
    """
    world = world or WorldConfig()
    root = Path(root)
    name = scene_name(index)
    n_key = int(math.floor(duration_s / (DT * SWEEPS_PER_KEYFRAME) + 1e-9)) + 1
    n_steps = (n_key - 1) * SWEEPS_PER_KEYFRAME + 1
    world_rng = np.random.default_rng(np.random.SeedSequence([seed, index, 0]))
    lidar_rng = np.random.default_rng(np.random.SeedSequence([seed, index, 1]))
    label_rng = np.random.default_rng(np.random.SeedSequence([seed, index, 2]))
    scene = simulate_scene(world_rng, (n_steps - 1) * DT, world)
    spec = LidarSpec()
    agents = scene.agents
    n_agents = len(agents.category)
    fixed = static_prisms(scene)

    key = (seed, index)
    scene_tok, log_tok, cs_tok = token("scene", *key), token("log", *key), token("cs", *key)
    sensor_tok = token("sensor", CHANNEL)
    t0 = BASE_TIMESTAMP + index * SCENE_SPACING_US
    stamps = [t0 + k * int(round(DT * 1e6)) for k in range(n_steps)]
    sample_tok = [token("sample", *key, j) for j in range(n_key)]
    sd_tok = [token("sample_data", *key, k) for k in range(n_steps)]
    (root / "samples" / CHANNEL).mkdir(parents=True, exist_ok=True)
    (root / "sweeps" / CHANNEL).mkdir(parents=True, exist_ok=True)

    rows: dict[str, list] = {t: [] for t in TABLES}
    cal_q = yaw_to_quat(LIDAR_YAW)
    # Keyframe observations per agent: points, unoccluded beams, distance.
    pts = np.zeros((n_key, n_agents), dtype=np.int64)
    unocc = np.zeros((n_key, n_agents), dtype=np.int64)
    dist = np.full((n_key, n_agents), np.inf)
    boxes = np.zeros((n_key, n_agents, 10))
    for k in range(n_steps):
        yaw = scene.ego_yaw[k]
        ego_xyz = np.array([scene.ego_x[k], scene.ego_y[k], scene.ego_z[k]])
        c, s = math.cos(yaw), math.sin(yaw)
        lx, ly, lz = LIDAR_TRANSLATION
        sensor = ego_xyz + np.array([c * lx - s * ly, s * lx + c * ly, lz])
        prisms = Prisms.concat([fixed, agent_prisms(scene, k)])
        sweep = cast_sweep(spec, sensor, yaw + LIDAR_YAW, prisms, scene.ground, lidar_rng)
        key_frame = k % SWEEPS_PER_KEYFRAME == 0
        folder = "samples" if key_frame else "sweeps"
        rel = f"{folder}/{CHANNEL}/{name}__{CHANNEL}__{stamps[k]}.pcd.bin"
        sweep.points.tofile(root / rel)
        ego_tok = token("ego_pose", *key, k)
        rows["ego_pose"].append(
            {
                "token": ego_tok,
                "timestamp": stamps[k],
                "rotation": yaw_to_quat(yaw).tolist(),
                "translation": ego_xyz.tolist(),
            }
        )
        rows["sample_data"].append(
            {
                "token": sd_tok[k],
                "sample_token": sample_tok[-(-k // SWEEPS_PER_KEYFRAME)],
                "ego_pose_token": ego_tok,
                "calibrated_sensor_token": cs_tok,
                "timestamp": stamps[k],
                "fileformat": "pcd",
                "is_key_frame": key_frame,
                "height": 0,
                "width": 0,
                "filename": rel,
                "prev": sd_tok[k - 1] if k > 0 else "",
                "next": sd_tok[k + 1] if k + 1 < n_steps else "",
            }
        )
        if key_frame:
            j = k // SWEEPS_PER_KEYFRAME
            own = sweep.owner[sweep.owner >= 0]
            pts[j] = np.bincount(own, minlength=n_agents)
            unocc[j, sweep.seen_agents] = sweep.unoccluded
            boxes[j] = boxes_at(scene, k)
            dist[j] = np.hypot(boxes[j, :, 0] - sensor[0], boxes[j, :, 1] - sensor[1])

    for j in range(n_key):
        rows["sample"].append(
            {
                "token": sample_tok[j],
                "timestamp": stamps[j * SWEEPS_PER_KEYFRAME],
                "scene_token": scene_tok,
                "prev": sample_tok[j - 1] if j > 0 else "",
                "next": sample_tok[j + 1] if j + 1 < n_key else "",
            }
        )

    # An instance is annotated at every keyframe from the first to the last one where it has
    # LiDAR points within ANNOTATION_RANGE (one unbroken chain, as in nuScenes).
    visible = (pts > 0) & (dist <= ANNOTATION_RANGE)
    for i in np.nonzero(visible.any(axis=0))[0]:
        keys = np.nonzero(visible[:, i])[0]
        span = range(int(keys[0]), int(keys[-1]) + 1)
        inst_tok = token("instance", *key, int(i))
        ann_tok = [token("sample_annotation", *key, int(i), j) for j in span]
        category = agents.category[i]
        keys_k = np.array(span) * SWEEPS_PER_KEYFRAME
        labelled = jitter_boxes(label_rng, boxes[list(span), i], agents.yaw[i, keys_k],
                                world.annotation_jitter)  # fmt: skip
        for n, j in enumerate(span):
            box = labelled[n]
            speed = float(agents.speed[i, j * SWEEPS_PER_KEYFRAME])
            rows["sample_annotation"].append(
                {
                    "token": ann_tok[n],
                    "sample_token": sample_tok[j],
                    "instance_token": inst_tok,
                    "visibility_token": _visibility(int(pts[j, i]), int(unocc[j, i])),
                    "attribute_tokens": [
                        token("attribute", a)
                        for a in _attribute(
                            int(agents.attr_family[i]), bool(agents.parked[i]), speed
                        )  # fmt: skip
                    ],
                    "translation": box[:3].tolist(),
                    "size": box[3:6].tolist(),
                    "rotation": box[6:10].tolist(),
                    "prev": ann_tok[n - 1] if n > 0 else "",
                    "next": ann_tok[n + 1] if n + 1 < len(ann_tok) else "",
                    "num_lidar_pts": int(pts[j, i]),
                    "num_radar_pts": 0,
                }
            )
        rows["instance"].append(
            {
                "token": inst_tok,
                "category_token": token("category", category),
                "nbr_annotations": len(ann_tok),
                "first_annotation_token": ann_tok[0],
                "last_annotation_token": ann_tok[-1],
            }
        )

    rows["calibrated_sensor"].append(
        {
            "token": cs_tok,
            "sensor_token": sensor_tok,
            "translation": list(LIDAR_TRANSLATION),
            "rotation": cal_q.tolist(),
            "camera_intrinsic": [],
        }
    )
    date = time.strftime("%Y-%m-%d", time.gmtime(t0 / 1e6))
    rows["log"].append(
        {
            "token": log_tok,
            "logfile": f"synth-s{seed}-{index:04d}",
            "vehicle": "synth",
            "date_captured": date,
            "location": "synth-city",
        }
    )
    rows["scene"].append(
        {
            "token": scene_tok,
            "log_token": log_tok,
            "nbr_samples": n_key,
            "first_sample_token": sample_tok[0],
            "last_sample_token": sample_tok[-1],
            "name": name,
            "description": f"synthetic world, seed {seed}, scene {index}, busy "
            f"{scene.meta['busy']:.2f}",
        }
    )
    return rows


def _shared_tables(log_tokens: list[str], map_file: str) -> dict[str, list]:
    """The tables that all scenes share: sensor, category, attribute, visibility, map."""
    return {
        "sensor": [{"token": token("sensor", CHANNEL), "channel": CHANNEL, "modality": "lidar"}],
        "category": [
            {"token": token("category", c), "name": c, "description": f"nuScenes category {c}"}
            for c in NUSCENES_CATEGORIES
        ],
        "attribute": [
            {"token": token("attribute", a), "name": a, "description": d}
            for a, d in ATTRIBUTES.items()
        ],
        "visibility": [
            {"token": t, "level": lv, "description": f"visibility of whole object is {lv[1:]}%"}
            for t, lv in VISIBILITY
        ],
        "map": [
            {
                "token": token("map", map_file),
                "log_tokens": log_tokens,
                "category": "semantic_prior",
                "filename": map_file,
            }
        ],
    }


def split_names(names: list[str], fractions: tuple[float, float, float]) -> dict[str, list[str]]:
    """Consecutive train / val / test blocks of ``names`` by ``fractions`` (summing to 1).

    Counts are the floors of ``fraction * n`` plus the leftover scenes by largest remainder
    (ties to the earlier split); an empty split with a positive fraction then takes one scene
    from the largest split while that one has two or more.
    """
    n = len(names)
    exact = [f * n for f in fractions]
    counts = [int(math.floor(e + 1e-9)) for e in exact]
    by_remainder = sorted(range(3), key=lambda i: (-(exact[i] - counts[i]), i))
    for i in by_remainder[: n - sum(counts)]:
        counts[i] += 1
    for i in (i for i, f in enumerate(fractions) if f > 0):
        largest = max(range(3), key=lambda j: counts[j])
        if counts[i] == 0 and counts[largest] > 1:
            counts[largest] -= 1
            counts[i] = 1
    out, start = {}, 0
    for split, c in zip(("train", "val", "test"), counts, strict=True):
        out[split] = names[start : start + c]
        start += c
    return out


def _check_args(num_scenes, seed, duration_s, workers, splits) -> None:
    if not isinstance(num_scenes, int) or num_scenes < 1:
        raise ValueError(f"num_scenes must be an int >= 1, got {num_scenes!r}")
    if not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be an int >= 0, got {seed!r}")
    if not (isinstance(duration_s, (int, float)) and math.isfinite(duration_s) and duration_s >= 0):
        raise ValueError(f"duration_s must be a finite number of seconds >= 0, got {duration_s!r}")
    if not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an int >= 1, got {workers!r}")
    if len(splits) != 3 or min(splits) < 0 or abs(sum(splits) - 1.0) > 1e-6:
        raise ValueError(
            f"splits must be 3 fractions (train, val, test) >= 0 summing to 1, got {splits!r}"
        )


def generate_dataset(
    root: str | Path,
    num_scenes: int,
    seed: int = 0,
    duration_s: float = 20.0,
    version: str = "v1.0-trainval",
    workers: int = 1,
    progress: bool = True,
    splits: tuple[float, float, float] = (0.7, 0.15, 0.15),
    world: WorldConfig | dict | None = None,
) -> dict:
    """Write ``num_scenes`` synthetic scenes of ``duration_s`` seconds in nuScenes format.

    ``world``: a ``WorldConfig`` or its dict form (``annotation_jitter``, ``class_mix``,
    ``max_slope``); refused by name when it has unknown keys, categories or negative weights.

    Returns a summary: ``scenes``, ``samples``, ``sweeps``, ``annotations``, ``instances``,
    ``seconds`` (wall time) and ``root``.
    """
    _check_args(num_scenes, seed, duration_s, workers, tuple(splits))
    world = WorldConfig.from_dict(world)
    start = time.perf_counter()
    root = Path(root)
    (root / version).mkdir(parents=True, exist_ok=True)
    (root / "maps").mkdir(parents=True, exist_ok=True)
    indices = list(range(num_scenes))
    args = [(root, i, seed, float(duration_s), world) for i in indices]
    results: list[dict] = []

    def report(i: int, rows: dict) -> None:
        if progress:
            print(
                f"synth: {scene_name(i)} ({i + 1}/{num_scenes}): {len(rows['sample_data'])} "
                f"sweeps, {len(rows['sample_annotation'])} annotations, "
                f"{time.perf_counter() - start:.1f} s",
                file=sys.stderr,
            )

    if workers == 1:
        for a in args:
            results.append(generate_scene(*a))
            report(a[1], results[-1])
    else:
        with ProcessPoolExecutor(max_workers=min(workers, num_scenes)) as pool:
            for a, rows in zip(args, pool.map(generate_scene, *zip(*args, strict=True)),
                               strict=True):  # fmt: skip
                results.append(rows)
                report(a[1], rows)

    tables: dict[str, list] = {t: [] for t in TABLES}
    for rows in results:
        for t, r in rows.items():
            tables[t].extend(r)
    map_file = f"maps/{token('map', seed, num_scenes)}.png"
    img = (np.indices((64, 64)).sum(axis=0) % 16 * 16).astype(np.uint8)
    (root / map_file).write_bytes(_png_bytes(img))
    tables.update(_shared_tables([r["token"] for r in tables["log"]], map_file))
    for t in TABLES:
        with open(root / version / f"{t}.json", "w") as f:
            json.dump(tables[t], f, indent=0)
    names = [scene_name(i) for i in indices]
    with open(root / "splits.json", "w") as f:
        json.dump(split_names(names, tuple(splits)), f, indent=1)
    return {
        "scenes": num_scenes,
        "samples": len(tables["sample"]),
        "sweeps": len(tables["sample_data"]),
        "annotations": len(tables["sample_annotation"]),
        "instances": len(tables["instance"]),
        "seconds": time.perf_counter() - start,
        "root": str(root),
    }
