"""Preprocessing a tiny synthetic world into the clip cache: clips, resume, refusal, skips, CLI.

The world: 2 scenes of 3.5 s = 71 sweeps (indices 0..70), keyframes every 10 sweeps (0, 10, ..,
70). Train (history 30, 20 future + 1 for the pair): keyframes 29 <= s <= 49 -> 30, 40, two
pairs (30, 31), (40, 41). Val (history 25, stride 2): the release's walk takes every other
keyframe from the scene's first (0, 20, 40, 60) and keeps 24 <= s <= 50 -> 40 only: the first
usable keyframe (30, number 3) is odd, so it is not a val clip.
"""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest
import torch

from motionnet_pl.data import cache
from motionnet_pl.data.bev import occupancy
from motionnet_pl.data.cache import CacheError
from motionnet_pl.data.cache_index import load_cache
from motionnet_pl.data.cli import main as cli_main
from motionnet_pl.data.clips import ClipSettings, clip_indices, scene_instance_ids
from motionnet_pl.data.geometry import transform_points
from motionnet_pl.data.grid import Grid
from motionnet_pl.data.nuscenes import NuScenesReader, PointCloudError
from motionnet_pl.data.preprocess import preprocess
from motionnet_pl.data.synth import generate_dataset

GRID = Grid(x_range=(-16, 16), y_range=(-16, 16))  # H = W = 128, Z = 13
TRAIN_CLIPS = ["synth-0000_0030", "synth-0000_0040"]
TRAIN_PAIRS = [["synth-0000_0030", "synth-0000_0031"], ["synth-0000_0040", "synth-0000_0041"]]
VAL_CLIPS = ["synth-0001_0040"]


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    path = tmp_path_factory.mktemp("world")
    # splits (0.5, 0.5, 0): synth-0000 is train, synth-0001 val, through root/splits.json.
    generate_dataset(
        path, num_scenes=2, duration_s=3.5, seed=0, progress=False, splits=(0.5, 0.5, 0.0)
    )
    return path


@pytest.fixture(scope="module")
def built(root, tmp_path_factory):
    out = tmp_path_factory.mktemp("cache")
    manifest = preprocess(root, out, grid=GRID, progress=False)
    return out, manifest


def _npz_files(out):
    return sorted(p.relative_to(out).as_posix() for p in out.rglob("*.npz"))


def _mtimes(out):
    return {p: p.stat().st_mtime_ns for p in out.rglob("*.npz")}


def test_clip_indices_rule():
    sweeps = [{"is_key_frame": i % 10 == 0} for i in range(100)]  # keyframes 0, 10, .., 90
    assert clip_indices(sweeps, 30, 20, 1, pair=True) == [30, 40, 50, 60, 70]  # s + 21 <= 99
    # Every other keyframe from the first (0, 20, 40, 60, 80), then 24 <= s <= 79.
    assert clip_indices(sweeps, 25, 20, 2, pair=False) == [40, 60]
    assert clip_indices(sweeps[:50], 30, 20, 1, pair=True) == []


def test_manifest_lists_clips_and_pairs(built):
    out, manifest = built
    hashes = {s: v["sha256"] for s, v in manifest["splits"].items()}
    lists = {s: {k: v[k] for k in ("clips", "pairs")} for s, v in manifest["splits"].items()}
    assert lists["train"] == {"clips": TRAIN_CLIPS, "pairs": TRAIN_PAIRS}
    assert lists["val"] == {"clips": VAL_CLIPS, "pairs": []}
    assert lists["test"] == {"clips": [], "pairs": []}
    # One hash per clip file: the keyframe clips and the second clips of the train pairs.
    files = {"train": {c for p in TRAIN_PAIRS for c in p} | set(TRAIN_CLIPS), "val": set(VAL_CLIPS)}
    assert set(hashes["train"]) == files["train"] and set(hashes["val"]) == files["val"]
    for split, table in hashes.items():
        for cid, digest in table.items():
            path = cache.clip_path(out, split, cid)
            assert digest == hashlib.sha256(path.read_bytes()).hexdigest()
    assert manifest["counts"]["train"] == {"scenes": 1, "clips": 2, "pairs": 2}
    assert manifest["counts"]["val"] == {"scenes": 1, "clips": 1, "pairs": 0}
    assert manifest["skipped"] == [] and manifest["counts"]["skipped"] == 0
    assert manifest["config"]["num_frames"] == 5 and manifest["config"]["grid"] == GRID.to_dict()
    assert json.loads((out / "manifest.json").read_text()) == manifest
    expected = [f"train/synth-0000/{c}.npz" for c in ("synth-0000_0030", "synth-0000_0031")]
    expected += [f"train/synth-0000/{c}.npz" for c in ("synth-0000_0040", "synth-0000_0041")]
    expected += [f"val/synth-0001/{c}.npz" for c in VAL_CLIPS]
    assert _npz_files(out) == sorted(expected)
    assert not list(out.rglob(cache.TEMP_PREFIX + "*"))


def test_clip_content_matches_the_reader(root, built):
    out, _ = built
    reader = NuScenesReader(root)
    scene = reader.scene_by_name("synth-0000")
    sweeps = reader.lidar_sweeps(scene["token"])
    clip = cache.read_clip(cache.clip_path(out, "train", "synth-0000_0030"), (5, 13, 128, 128), 20)
    occ = np.zeros(5 * 13 * 128 * 128, bool)
    occ[clip["occ"]] = True
    occ = occ.reshape(5, 13, 128, 128)
    # Frame 4 (last) is sweep 30 itself, frame 0 is sweep 30 - 4 * 4 = 14 moved into sweep 30.
    np.testing.assert_array_equal(
        occ[4], occupancy(reader.points_in_frame(sweeps[30], sweeps[30]), GRID)
    )
    np.testing.assert_array_equal(
        occ[0], occupancy(reader.points_in_frame(sweeps[14], sweeps[30]), GRID)
    )
    assert not np.array_equal(occ[0], occ[4])
    np.testing.assert_allclose(clip["sensor_to_global"], reader.sensor_to_global(sweeps[30]))
    assert int(clip["timestamp"]) == sweeps[30]["timestamp"]

    # A moving instance: its cells' 1 s displacement is its box centre's motion in the sensor
    # frame of sweep 30 (up to the box's rotation about its own centre: < 0.5 m here).
    ids = scene_instance_ids(reader, scene)
    token_of = {v: k for k, v in ids.items()}
    to_sensor = np.linalg.inv(reader.sensor_to_global(sweeps[30]))
    best = None
    for inst in np.unique(clip["instance"][clip["instance"] > 0]):
        tok = token_of[int(inst)]
        now, later = reader.boxes_at(sweeps[30]).get(tok), reader.boxes_at(sweeps[50]).get(tok)
        if now is None or later is None:
            continue
        c = transform_points(to_sensor, np.stack([now[:3], later[:3]]))
        motion = c[1, :2] - c[0, :2]
        if best is None or np.linalg.norm(motion) > np.linalg.norm(best[1]):
            best = (inst, motion)
    assert best is not None, "no instance of the clip has a box at sweeps 30 and 50"
    inst, motion = best
    assert np.linalg.norm(motion) > 1.0
    rows = (clip["instance"] == inst) & clip["valid"][:, 19]
    assert rows.any() and clip["state"][rows].all()
    assert np.abs(clip["disp"][rows, 19] - motion).max() < 0.5

    # The pair's second clip shares the scene-global ids of the instances it sees.
    second = cache.read_clip(cache.clip_path(out, "train", "synth-0000_0031"))
    common = set(np.unique(clip["instance"])) & set(np.unique(second["instance"]))
    assert len(common - {0}) >= 1 and max(common) <= len(ids)


def test_rerun_reuses_every_clip(root, built):
    out, manifest = built
    before = _mtimes(out)
    again = preprocess(root, out, grid=GRID, progress=False)
    assert again == manifest
    assert _mtimes(out) == before


def test_other_config_is_refused_naming_the_field(root, built):
    out, _ = built
    with pytest.raises(CacheError, match="built with num_frames=5, requested 3; use another --out"):
        preprocess(root, out, grid=GRID, num_frames=3, progress=False)
    with pytest.raises(CacheError, match="grid.x_range"):
        preprocess(root, out, progress=False)


def test_damaged_clips_are_rebuilt(root, built):
    out, manifest = built
    damaged = cache.clip_path(out, "train", "synth-0000_0030")
    deleted = cache.clip_path(out, "train", "synth-0000_0041")
    original = cache.read_clip(damaged)
    damaged.write_bytes(damaged.read_bytes()[:100])
    deleted.unlink()
    (damaged.parent / (cache.TEMP_PREFIX + "synth-0000_0030.npz.x")).write_bytes(b"half")
    before = {p: t for p, t in _mtimes(out).items() if p != damaged}
    assert preprocess(root, out, grid=GRID, progress=False) == manifest
    after = _mtimes(out)
    assert {p: after[p] for p in before} == before
    rebuilt = cache.read_clip(damaged)
    for key, value in original.items():
        np.testing.assert_array_equal(rebuilt[key], value, err_msg=key)
    assert cache.is_valid_clip(deleted)
    assert not list(out.rglob(cache.TEMP_PREFIX + "*"))


def test_bad_sweep_file_is_a_counted_skip_or_raises(root, tmp_path):
    reader = NuScenesReader(root)
    sweeps = reader.lidar_sweeps(reader.scene_by_name("synth-0001")["token"])
    bad = root / sweeps[40]["filename"]  # the current sweep of val clip synth-0001_0040
    data = bad.read_bytes()
    splits = {"train": ["synth-0000"], "val": ["synth-0001"]}  # train keeps the cache non-empty

    def val_files():
        return [f for f in _npz_files(tmp_path) if f.startswith("val/")]

    try:
        bad.write_bytes(data[:-3])
        manifest = preprocess(root, tmp_path, grid=GRID, splits=splits, progress=False)
        assert manifest["splits"]["val"]["clips"] == []
        assert manifest["counts"]["skipped"] == 1
        (skip,) = manifest["skipped"]
        assert skip["item"] == "synth-0001_0040"
        assert bad.name in skip["reason"] and "truncated" in skip["reason"]
        assert val_files() == []
        with pytest.raises(PointCloudError, match=bad.name):
            preprocess(root, tmp_path, grid=GRID, splits=splits, progress=False, on_error="raise")
        assert val_files() == []
    finally:
        bad.write_bytes(data)
    manifest = preprocess(root, tmp_path, grid=GRID, splits=splits, progress=False)
    assert manifest["splits"]["val"]["clips"] == VAL_CLIPS


def test_short_and_absent_scenes_are_reported(root, tmp_path):
    # val keeps its clips; train's only scene is too short for 80 sweeps of history.
    splits = {"train": ["synth-0000", "scene-0999"], "val": ["synth-0001"]}
    manifest = preprocess(
        root, tmp_path, grid=GRID, splits=splits, history_train=80, progress=False
    )
    assert manifest["counts"]["train"] == {"scenes": 1, "clips": 0, "pairs": 0}
    assert manifest["counts"]["val"]["clips"] == len(VAL_CLIPS)
    items = {s["item"]: s["reason"] for s in manifest["skipped"]}
    assert "1 of 2 listed scenes are not in the dataset: scene-0999" in items["split train"]
    assert "scene too short for a clip: 71 sweeps" in items["synth-0000"]
    assert manifest["skipped_kinds"] == {
        "split lists scenes not in the dataset": 1,
        "scene too short": 1,
    }


def test_a_cache_left_without_clips_is_an_error_naming_why(root, tmp_path):
    splits = {"train": ["synth-0000", "scene-0999"]}
    with pytest.raises(CacheError) as err:
        preprocess(root, tmp_path, grid=GRID, splits=splits, history_train=80, progress=False)
    text = str(err.value)
    assert text.startswith(f"no clips for the cache at {tmp_path} (1 scenes tried): ")
    assert "1 scene too short (e.g. synth-0000: scene too short for a clip: 71 sweeps, " in text
    assert "scene-0999" in text
    assert not (tmp_path / cache.MANIFEST_NAME).exists()  # no manifest of an empty cache


def test_a_frame_spacing_that_leaves_every_scene_too_short_is_one_line(root, tmp_path, capsys):
    # 5 frames 20 sweeps apart need 81 sweeps back: both 71-sweep scenes are too short.
    args = ["preprocess", "--root", str(root), "--out", str(tmp_path), "--spacing", "20"]
    assert cli_main([*args, "--grid-crop", "16", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no clips for the cache" in err
    assert "2 scene too short" in err and "frame_spacing 20" in err


def test_load_cache(built, tmp_path):
    out, manifest = built
    assert load_cache(out) == manifest
    assert load_cache(out, {"num_frames": 5, "grid": GRID.to_dict()}) == manifest
    with pytest.raises(CacheError, match="num_frames=5, requested 3"):
        load_cache(out, {"num_frames": 3})
    with pytest.raises(CacheError, match=f"no cache at {tmp_path}: run `motionnet-data preprocess"):
        load_cache(tmp_path)


def test_cli_info_and_error(built, tmp_path, capsys):
    out, _ = built
    assert cli_main(["info", "--cache", str(out)]) == 0
    text = capsys.readouterr().out
    assert "train: 1 scenes, 2 clips, 2 pairs" in text and "skipped: 0" in text
    assert cli_main(["info", "--cache", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no cache at" in err


def test_two_workers_give_the_same_cache(root, built, tmp_path):
    _, manifest = built
    again = preprocess(root, tmp_path, grid=GRID, workers=2, progress=False)
    assert again["splits"] == manifest["splits"] and again["skipped"] == []
    a = cache.read_clip(cache.clip_path(tmp_path, "val", "synth-0001_0040"))
    b = cache.read_clip(cache.clip_path(built[0], "val", "synth-0001_0040"))
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


# --- the hand-built mini dataset: bad values, hostile names, unknown categories (issue 20) ----
# Settings under which the mini scene (23 sweeps, keyframes at sweep indices 2, 12, 22) has two
# clips: 2 frames 1 sweep apart, 1 future step, no pairs -> current sweeps 2 and 12.
MINI = dict(
    grid=GRID,
    num_frames=2,
    frame_spacing=1,
    future_steps=1,
    history_train=2,
    train_pairs=False,
    progress=False,
)


def _mini(mini_nuscenes, out, **kw):
    return preprocess(mini_nuscenes.root, out, splits={"train": ["scene-0001"]}, **{**MINI, **kw})


def _edit(mini, table, token, field, value):
    records = mini.load_table(table)
    next(r for r in records if r["token"] == token)[field] = value
    mini.save_table(table, records)


def test_mini_dataset_gives_two_clips(mini_nuscenes, tmp_path):
    manifest = _mini(mini_nuscenes, tmp_path)
    assert manifest["splits"]["train"]["clips"] == ["scene-0001_0002", "scene-0001_0012"]
    assert manifest["skipped"] == [] and manifest["skipped_kinds"] == {}


@pytest.mark.parametrize(
    ("table", "token", "field", "value"),
    [
        # The past frame of clip 0012 is sweep 11.
        ("ego_pose", "ego-lidar-11", "translation", [float("nan"), 0.0, 0.0]),
        ("ego_pose", "ego-lidar-12", "rotation", [0.0, 0.0, 0.0, 0.0]),
        # Clip 0012's future sweep 13 belongs to keyframe 2: its boxes come from sample-2.
        ("sample_annotation", "ann-inst-car-2", "size", [2.2, 0.0, 1.6]),
        ("sample_annotation", "ann-inst-ped-2", "rotation", [0.0, 0.0, 0.0, 0.0]),
    ],
)
def test_a_bad_value_drops_its_clip_naming_table_token_and_field(
    mini_nuscenes, tmp_path, table, token, field, value
):
    _edit(mini_nuscenes, table, token, field, value)
    manifest = _mini(mini_nuscenes, tmp_path)
    assert manifest["splits"]["train"]["clips"] == ["scene-0001_0002"]
    (skip,) = manifest["skipped"]
    assert skip["item"] == "scene-0001_0012"
    assert skip["reason"].startswith(
        f"NuScenesValueError: table {table!r} record {token}: field {field!r} is "
    )
    assert manifest["skipped_kinds"] == {"non-finite or degenerate value": 1}
    assert manifest["counts"]["skipped"] == 1


def test_cli_summary_counts_skipped_kinds(mini_nuscenes, tmp_path, capsys):
    _edit(mini_nuscenes, "ego_pose", "ego-lidar-11", "translation", [float("nan"), 0.0, 0.0])
    _mini(mini_nuscenes, tmp_path)
    assert cli_main(["info", "--cache", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "skipped: 1 (1 non-finite or degenerate value)" in out
    assert "scene-0001_0012: NuScenesValueError: table 'ego_pose' record ego-lidar-11" in out


@pytest.mark.parametrize("name", ["../evil", "/tmp/evil-scene", "a/b"])
def test_a_hostile_scene_name_is_refused_by_name(mini_nuscenes, tmp_path, name):
    name = name.replace("/tmp", str(tmp_path))
    _edit(mini_nuscenes, "scene", "scene-tok", "name", name)
    out = tmp_path / "cache"
    with pytest.raises(CacheError) as err:
        preprocess(mini_nuscenes.root, out, splits={"train": [name]}, **MINI)
    assert f"scene name in split 'train' {name!r} is not a plain file name" in str(err.value)
    written = sorted(p for p in tmp_path.rglob("*.npz"))
    assert written == []  # nothing written, inside the cache or out of it


@pytest.mark.parametrize("split", ["..", "../../x", "/abs", ""])
def test_a_hostile_split_name_is_refused(mini_nuscenes, tmp_path, split):
    with pytest.raises(CacheError, match=f"split name {split!r} is not a plain file name"):
        preprocess(mini_nuscenes.root, tmp_path / "c", splits={split: ["scene-0001"]}, **MINI)
    assert not (tmp_path / "c").exists()


def test_unknown_category_dropping_every_clip_is_an_error_with_a_switch(
    mini_nuscenes, tmp_path, monkeypatch
):
    cats = mini_nuscenes.load_table("category")
    for c in cats:
        if c["name"] == "vehicle.car":  # the car is in every keyframe: every clip drops
            c["name"] = "vehicle.hovercraft"
    mini_nuscenes.save_table("category", cats)
    with pytest.raises(CacheError) as err:
        _mini(mini_nuscenes, tmp_path / "strict")
    text = str(err.value)
    assert "2 unknown category (e.g. scene-0001_0002: NuScenesCategoryError: instance " in text
    assert "'vehicle.hovercraft'" in text and "--no-strict-categories" in text

    lenient = _mini(mini_nuscenes, tmp_path / "lenient", strict_categories=False)
    assert lenient["splits"]["train"]["clips"] == ["scene-0001_0002", "scene-0001_0012"]
    assert lenient["config"]["unknown_categories"] == "others"

    # The CLI flag reaches preprocess (the CLI's 30-sweep history is longer than the mini scene).
    import motionnet_pl.data.preprocess as pre

    seen = {}
    monkeypatch.setattr(
        pre, "preprocess", lambda root, out, st, **kw: seen.update(st=st) or lenient
    )
    args = ["preprocess", "--root", str(mini_nuscenes.root), "--out", str(tmp_path / "cli")]
    assert cli_main([*args, "--no-strict-categories"]) == 0
    assert seen["st"].strict_categories is False
    assert cli_main(args) == 0 and seen["st"].strict_categories is True
    # Without options the CLI's settings are ClipSettings' defaults, field for field.
    assert seen["st"] == ClipSettings()


def test_an_input_grid_too_large_for_the_machine_is_refused_before_any_write(
    root, tmp_path, capsys, monkeypatch
):
    import motionnet_pl.config.schema as schema

    # --grid-crop 16: 128 x 128 x 13 cells, 5 frames: 2 * 5 * 13 * 16384 = 2,129,920 bytes.
    monkeypatch.setattr(schema, "machine_memory_bytes", lambda: 2_000_000)
    out = tmp_path / "c"
    args = ["preprocess", "--root", str(root), "--out", str(out), "--grid-crop", "16"]
    assert cli_main([*args, "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err == (
        "error: preprocess: a 128 x 128 x 13 input grid with 5 "
        "frames (the dense occupancy of one clip): about 2.1 MB of memory, more than this "
        "machine's 2.0 MB; use a coarser --voxel (data.grid.voxel_size) or a smaller "
        "--grid-crop\n"
    )
    assert not out.exists()


def test_streaming_sees_the_occupancy_the_cache_holds(root, built):
    """The one voxeliser (``data.bev``): the streaming predictor fed sweeps 14 .. 30 builds the
    very input that the cache holds for the clip at sweep 30 (ego compensation, ego square)."""
    from motionnet_pl.deploy.streaming import StreamingPredictor
    from motionnet_pl.models.output import MotionNetOutput

    out, _ = built
    seen = []

    def model(bev):
        seen.append(bev[0].bool().numpy())
        b, _, _, h, w = bev.shape
        return MotionNetOutput(
            disp=torch.zeros(b, 20, 2, h, w),
            cls=torch.zeros(b, 5, h, w),
            state=torch.zeros(b, 2, h, w),
        )

    reader = NuScenesReader(root)
    sweeps = reader.lidar_sweeps(reader.scene_by_name("synth-0000")["token"])
    sp = StreamingPredictor(model, ClipSettings(grid=GRID))
    for sd in sweeps[14:31]:
        result = sp.push(reader.load_points(sd), reader.sensor_to_global(sd))
    assert result.history_complete
    clip = cache.read_clip(cache.clip_path(out, "train", "synth-0000_0030"), (5, 13, 128, 128), 20)
    occ = np.zeros(5 * 13 * 128 * 128, bool)
    occ[clip["occ"]] = True
    np.testing.assert_array_equal(seen[-1], occ.reshape(5, 13, 128, 128))
