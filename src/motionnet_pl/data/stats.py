"""Realism statistics of a nuScenes-format root (``motionnet-data stats ROOT``).

Three groups, each a plain dict of numbers (``dataset_stats`` gathers them):

- ``sweep_stats``: the LiDAR keyframe sweeps, in their sensor frame: points, z and planar-range
  distribution, occupied voxels per z layer and occupied BEV cells of the MotionNet grid
  (``Grid()``: 256 x 256 x 13 over [-32, 32]^2 x [-3, 2] m, the authors' cell convention);
  averaged over the sweeps read. ``point_stats`` is the same for one point array, so a real
  ``.pcd.bin`` can be measured by the same code.
- ``annotation_stats``: annotations and instances per nuScenes category and MotionNet class,
  the speed distribution per class (from consecutive keyframe boxes of an instance, m/s), the
  share of steps with exactly zero motion and of instances whose size never changes.
- ``static_model_stats``: the test clips of the root, built by the project's own preprocessing
  (``preprocess.preprocess``, so its clip selection) into a cache, then scored by
  ``MotionNetMetrics`` with zero predicted motion: the Static Model row (its errors are the
  true 1 s displacements), the share of moving cells, and the one-hot cells per class.

A root that is not nuScenes format fails in ``NuScenesReader`` with the first missing table or
file named (``NuScenesFormatError``).
"""

from __future__ import annotations

import tempfile
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

from motionnet_pl.data.bev import voxel_cells
from motionnet_pl.data.classes import CLASS_NAMES, category_to_class
from motionnet_pl.data.grid import Grid
from motionnet_pl.data.nuscenes import NuScenesFormatError, NuScenesReader, read_pcd_bin
from motionnet_pl.evaluation.paper import paper_rows

RANGE_BINS = (0.0, 10.0, 20.0, 32.0, 50.0, np.inf)
RANGE_LABELS = ("[0,10)", "[10,20)", "[20,32)", "[32,50)", "[50,inf)")
SPEED_PERCENTILES = (10, 50, 90)


def point_stats(points: np.ndarray, grid: Grid | None = None) -> dict:
    """Statistics of one sweep ``points`` [N, >=3] (sensor frame, metres).

    ``points``; ``z_min``, ``z_p5``, ``z_p50``, ``z_p95``; ``range_fraction`` (share of points per
    planar range bin, ``RANGE_LABELS``); ``occupied_voxels``, ``occupied_voxels_per_z`` [Z]
    (bottom layer first) and ``occupied_bev_cells`` on ``grid`` (default ``Grid()``).
    """
    grid = grid or Grid()
    p = np.asarray(points, dtype=np.float64)[:, :3]
    r = np.hypot(p[:, 0], p[:, 1])
    flat = np.unique(voxel_cells([p], grid)[0])  # into [H, W, Z]
    layers = np.bincount(flat % grid.Z, minlength=grid.Z)
    z5, z50, z95 = np.percentile(p[:, 2], (5, 50, 95)) if len(p) else (np.nan,) * 3
    return {
        "points": len(p),
        "z_min": float(p[:, 2].min()) if len(p) else np.nan,
        "z_p5": float(z5),
        "z_p50": float(z50),
        "z_p95": float(z95),
        "range_fraction": (np.histogram(r, RANGE_BINS)[0] / max(len(p), 1)).tolist(),
        "occupied_voxels": int(len(flat)),
        "occupied_voxels_per_z": layers.tolist(),
        "occupied_bev_cells": int(len(np.unique(flat // grid.Z))),
    }


def _mean_stats(per_sweep: list[dict]) -> dict:
    """Mean of each statistic over sweeps (lists elementwise); ``z_min`` is the minimum."""
    out: dict = {"sweeps": len(per_sweep)}
    for key in per_sweep[0]:
        values = np.array([s[key] for s in per_sweep], dtype=np.float64)
        out[key] = float(values.min()) if key == "z_min" else values.mean(axis=0).tolist()
    return out


def _keyframe_sweeps(reader: NuScenesReader, max_sweeps: int | None) -> list[dict]:
    """The LIDAR_TOP keyframe sample_data of every scene, spread evenly up to ``max_sweeps``."""
    keys = [sd for scene in reader.scenes for sd in reader.lidar_sweeps(scene["token"])
            if sd.get("is_key_frame")]  # fmt: skip
    if max_sweeps is not None and len(keys) > max_sweeps:
        keys = [keys[i] for i in np.linspace(0, len(keys) - 1, max_sweeps).round().astype(int)]
    return keys


def sweep_stats(reader: NuScenesReader, max_sweeps: int | None = 200) -> dict:
    """``point_stats`` averaged over the keyframe sweeps (at most ``max_sweeps``, spread)."""
    keys = _keyframe_sweeps(reader, max_sweeps)
    if not keys:
        raise NuScenesFormatError(f"{reader.root / reader.version}: no LIDAR_TOP keyframe sweeps")
    return _mean_stats([point_stats(reader.load_points(sd)) for sd in keys])


def annotation_stats(reader: NuScenesReader) -> dict:
    """Annotations per category and class, speeds per class, zero-motion and size noise shares.

    ``speed_percentiles[class]``: the 10th / 50th / 90th percentile of the speeds (m/s) of the
    annotation steps of that class (step = consecutive annotations of one instance, planar
    centre distance over time); ``stopped_share[class]``: share of its steps below 0.2 m/s;
    ``zero_step_share``: share of all steps whose centre did not move at all;
    ``constant_size_share``: share of instances (two or more annotations) whose size never
    changes.
    """
    per_cat: Counter = Counter()
    chains: dict[str, list[tuple[int, dict]]] = defaultdict(list)
    keyframes = 0
    for scene in reader.scenes:
        tok = scene["first_sample_token"]
        while tok:
            sample = reader.get("sample", tok)
            keyframes += 1
            for a in reader.sample_annotations(tok):
                chains[a["instance_token"]].append((int(sample["timestamp"]), a))
            tok = sample["next"]
    inst_cat = {}
    for inst in chains:
        record = reader.get("instance", inst)
        inst_cat[inst] = reader.get("category", record["category_token"])["name"]
    per_class: Counter = Counter()
    for inst, anns in chains.items():
        per_cat[inst_cat[inst]] += len(anns)
        per_class[category_to_class(inst_cat[inst], strict=False)] += len(anns)
    instances_per_class: Counter = Counter(category_to_class(c, strict=False)
                                           for c in inst_cat.values())  # fmt: skip
    speeds: dict[int, list[float]] = defaultdict(list)
    zero_steps = steps = constant = multi = 0
    for inst, timed in chains.items():
        if len(timed) < 2:
            continue
        timed.sort(key=lambda ta: ta[0])
        xyz = np.array([a["translation"] for _, a in timed], dtype=np.float64)
        size = np.array([a["size"] for _, a in timed], dtype=np.float64)
        t = np.array([ts for ts, _ in timed], dtype=np.float64) * 1e-6
        dist = np.hypot(*np.diff(xyz[:, :2], axis=0).T)
        dt = np.maximum(np.diff(t), 1e-6)
        speeds[category_to_class(inst_cat[inst], strict=False)] += (dist / dt).tolist()
        zero_steps += int(np.sum(np.all(np.diff(xyz, axis=0) == 0, axis=1)))
        steps += len(dist)
        multi += 1
        constant += int(np.all(size == size[0]))
    return {
        "annotations": sum(per_cat.values()),
        "instances": len(chains),
        "keyframes": keyframes,
        "annotations_per_category": dict(sorted(per_cat.items(), key=lambda kv: -kv[1])),
        "annotations_per_class": {CLASS_NAMES[c]: per_class[c] for c in range(1, 5)},
        "instances_per_class": {CLASS_NAMES[c]: instances_per_class[c] for c in range(1, 5)},
        "speed_percentiles": {
            CLASS_NAMES[c]: np.percentile(v, SPEED_PERCENTILES).tolist()
            for c, v in sorted(speeds.items())
        },
        "stopped_share": {
            CLASS_NAMES[c]: float(np.mean(np.asarray(v) < 0.2)) for c, v in sorted(speeds.items())
        },
        "zero_step_share": zero_steps / steps if steps else np.nan,
        "constant_size_share": constant / multi if multi else np.nan,
    }


def static_model_stats(
    root: str | Path,
    version: str | None = None,
    cache_dir: str | Path | None = None,
    max_test_scenes: int | None = None,
    workers: int = 1,
) -> dict:
    """The Static Model row of the root's test clips, moving-cell share and cells per class.

    The test scenes come from ``root/splits.json`` (else the packaged nuScenes split; at most
    ``max_test_scenes``); their clips are built by ``preprocess`` on the default ``Grid()``
    into ``cache_dir`` (a temporary folder when None) and scored with zero predicted motion.
    Returns ``clips``, ``err_{static,slow,fast}_{mean,median}`` (m), ``moving_cell_share``
    (share of non-empty evaluated cells whose state is moving), ``cells_per_class`` (one-hot
    non-empty evaluated cells) and ``group_cells`` (cells per motion group).
    """
    from motionnet_pl.data.preprocess import preprocess
    from motionnet_pl.data.splits import resolve_splits

    test = resolve_splits(root, None).get("test", [])
    if max_test_scenes is not None:
        test = test[:max_test_scenes]
    if not test:
        raise NuScenesFormatError(f"{root}: its split has no test scenes")
    with tempfile.TemporaryDirectory(prefix="motionnet-stats-") as tmp:
        out = Path(cache_dir) if cache_dir is not None else Path(tmp)
        preprocess(root, out, splits={"test": test}, workers=workers, progress=False,
                   version=version, on_error="raise")  # fmt: skip
        return {"test_scenes": len(test), **static_model_row(out, "test")}


def static_model_row(cache_dir: str | Path, split: str = "test", border: int | None = None) -> dict:
    """The Static Model row of the clips of ``split`` in a clip cache (any grid), moving-cell
    share and one-hot cells per class, on cells ``border`` or more cells from the crop's edge
    (default: ``MotionNetMetrics``'); the keys of ``static_model_stats`` but ``test_scenes``."""
    import torch

    from motionnet_pl.data.dataset import ClipDataset
    from motionnet_pl.evaluation.metrics import MotionNetMetrics

    data = ClipDataset(cache_dir, split)
    metric = MotionNetMetrics() if border is None else MotionNetMetrics(border=border)
    border = metric.border
    moving = evaluated = 0
    group = Counter()
    cells = np.zeros(len(CLASS_NAMES), dtype=np.int64)
    for i in range(len(data)):
        item = data[i]
        disp, valid, cat = item["disp"][None], item["valid"][None], item["cat"][None]
        non_empty = item["non_empty"][None]
        metric.update(torch.zeros_like(disp), cat, disp, valid, cat, non_empty)
        h, w = non_empty.shape[1:]
        region = torch.zeros((h, w), dtype=torch.bool)
        region[border : h - border, border : w - border] = True
        region &= item["non_empty"]
        moving += int((item["state"].bool() & region).sum())
        evaluated += int(region.sum())
        one_hot = region & (item["cat"].max(dim=0).values >= 1 - 1e-6)
        cells += np.bincount(item["cat"].argmax(dim=0)[one_hot].numpy(),
                             minlength=len(CLASS_NAMES))  # fmt: skip
    row = {k: float(v) for k, v in metric.compute().items() if k.startswith("err_")}
    for g in ("static", "slow", "fast"):
        group[g] = int(sum(len(e) for e in getattr(metric, f"err_{g}")))
    return {
        "clips": len(data),
        **row,
        "moving_cell_share": moving / evaluated if evaluated else np.nan,
        "cells_per_class": {CLASS_NAMES[c]: int(cells[c]) for c in range(len(CLASS_NAMES))},
        "group_cells": dict(group),
    }


def dataset_stats(
    root: str | Path,
    version: str | None = None,
    max_sweeps: int | None = 200,
    static_model: bool = True,
    cache_dir: str | Path | None = None,
    max_test_scenes: int | None = None,
    workers: int = 1,
) -> dict:
    """All three groups for ``root``: ``sweeps``, ``annotations``, ``static_model`` (or None)."""
    reader = NuScenesReader(root, version, strict_categories=False)
    return {
        "root": str(root),
        "version": reader.version,
        "scenes": len(reader.scenes),
        "sweeps": sweep_stats(reader, max_sweeps),
        "annotations": annotation_stats(reader),
        "static_model": static_model_stats(root, reader.version, cache_dir, max_test_scenes,
                                           workers) if static_model else None,
    }  # fmt: skip


def reference_sweep_stats(path: str | Path) -> dict:
    """``point_stats`` of one ``.pcd.bin`` file (e.g. the real nuScenes sweep)."""
    points, _ = read_pcd_bin(Path(path))
    return {"sweeps": 1, **point_stats(points)}


def _fmt(v, digits: int = 2) -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "-"
    if isinstance(v, (int, np.integer)) or digits == 0:
        return f"{v:,.0f}"
    return f"{v:.{digits}f}"


def format_stats(stats: dict, reference: dict | None = None) -> str:
    """The realism table as Markdown; ``reference`` (``reference_sweep_stats``) adds a column
    for the sweep figures, and the Static Model rows show the paper's values beside."""
    sw = stats["sweeps"]
    ref = reference or {}
    head = ["| figure | this root | reference |", "|---|---:|---:|"]
    rows = [f"| root | {stats['root']} ({stats['version']}, {stats['scenes']} scenes) | |"]

    def row(name, key, digits=2, index=None):
        a, b = sw.get(key), ref.get(key)
        if index is not None:
            a = a[index] if a is not None else None
            b = b[index] if b is not None else None
        rows.append(f"| {name} | {_fmt(a, digits)} | {_fmt(b, digits)} |")

    rows.append(f"| keyframe sweeps read | {sw['sweeps']} | {ref.get('sweeps', '')} |")
    row("points per sweep", "points", 0)
    for key in ("z_min", "z_p5", "z_p50", "z_p95"):
        row(f"{key.replace('_', ' ')} (m)", key)
    for i, label in enumerate(RANGE_LABELS):
        row(f"range fraction {label} m", "range_fraction", 3, i)
    row("occupied voxels", "occupied_voxels", 0)
    for i in range(len(sw["occupied_voxels_per_z"])):
        dz = Grid().voxel_size[2]
        z0 = (np.floor(Grid().z_range[0] / dz) + i) * dz
        row(f"occupied voxels, z layer {i} [{z0:.1f}, {z0 + dz:.1f}) m", "occupied_voxels_per_z",
            0, i)  # fmt: skip
    row("occupied BEV cells", "occupied_bev_cells", 0)

    an = stats["annotations"]
    lines = ["\n".join(head + rows), ""]
    lines.append(
        f"annotations {an['annotations']:,} on {an['keyframes']:,} keyframes "
        f"({an['annotations'] / max(an['keyframes'], 1):.1f} per keyframe), "
        f"instances {an['instances']:,}; steps with exactly zero motion "
        f"{100 * an['zero_step_share']:.1f} %, instances of constant size "
        f"{100 * an['constant_size_share']:.1f} %"
    )
    lines += ["", "| class | instances | annotations | speed p10 / p50 / p90 (m/s) | stopped |",
              "|---|---:|---:|---|---:|"]  # fmt: skip
    for c in CLASS_NAMES[1:]:
        sp = an["speed_percentiles"].get(c)
        sp_txt = " / ".join(f"{v:.2f}" for v in sp) if sp else "-"
        stop = an["stopped_share"].get(c)
        lines.append(
            f"| {c} | {an['instances_per_class'][c]:,} | {an['annotations_per_class'][c]:,} | "
            f"{sp_txt} | {_fmt(stop)} |"
        )
    lines += ["", "annotations per category: " + ", ".join(
        f"{k} {v:,}" for k, v in an["annotations_per_category"].items())]  # fmt: skip

    sm = stats.get("static_model")
    if sm is not None:
        lines += [
            "",
            f"Static Model on {sm['clips']} test clips of {sm['test_scenes']} scenes "
            f"(Grid(), border 8); moving cells {100 * sm['moving_cell_share']:.2f} % of "
            "non-empty cells",
            "",
            "| Static Model | static mean | static median | slow mean | slow median | fast mean "
            "| fast median |",
            "|---|---:|---:|---:|---:|---:|---:|",
        ]
        keys = [f"err_{g}_{s}" for g in ("static", "slow", "fast") for s in ("mean", "median")]
        lines.append("| this root | " + " | ".join(_fmt(sm[k]) for k in keys) + " |")
        paper = paper_rows()["Static Model"]
        lines.append("| paper (Table 1) | " + " | ".join(_fmt(paper[k]) for k in keys) + " |")
        lines.append("")
        lines.append("cells per group: " + ", ".join(f"{g} {n:,}" for g, n in
                                                     sm["group_cells"].items()))  # fmt: skip
        lines.append("one-hot cells per class: " + ", ".join(
            f"{c} {n:,}" for c, n in sm["cells_per_class"].items()))  # fmt: skip
    return "\n".join(lines)
