"""The synthetic world: nuScenes tables that hold together, sweeps that look like the real one."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from motionnet_pl.data.classes import NUSCENES_CATEGORIES
from motionnet_pl.data.geometry import points_in_box, transform_matrix, transform_points
from motionnet_pl.data.grid import Grid
from motionnet_pl.data.synth import generate_dataset
from motionnet_pl.data.synth.writer import TABLES, split_names

REAL = Path(__file__).resolve().parents[2].parent / "shared/data/nuscenes_samples"
REAL_SWEEP = (
    REAL / "samples/LIDAR_TOP/n015-2018-07-24-11-22-45+0800__LIDAR_TOP__1532402927647951.pcd.bin"
)
VERSION = "v1.0-trainval"
HEX32 = re.compile(r"^[0-9a-f]{32}$")


def _tables(root: Path) -> dict[str, list[dict]]:
    return {t: json.loads((root / VERSION / f"{t}.json").read_text()) for t in TABLES}


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth")
    # The true boxes (no labelling noise), so that box geometry can be checked exactly.
    summary = generate_dataset(root, 1, seed=0, duration_s=2.0, progress=False,
                               world={"annotation_jitter": False})  # fmt: skip
    return root, summary, _tables(root)


def _load(root: Path, sd: dict) -> np.ndarray:
    return np.fromfile(root / sd["filename"], dtype=np.float32).reshape(-1, 5)


def test_all_tables_exist_and_every_reference_resolves(world):
    root, summary, t = world
    by_token = {}
    for name in TABLES:
        assert isinstance(t[name], list) and t[name], f"{name}.json is empty"
        tokens = [r["token"] for r in t[name]]
        assert len(set(tokens)) == len(tokens), f"duplicate tokens in {name}"
        by_token[name] = {r["token"]: r for r in t[name]}
    for name in set(TABLES) - {"visibility"}:
        assert all(HEX32.match(tok) for tok in by_token[name]), name
    assert sorted(by_token["visibility"]) == ["1", "2", "3", "4"]

    def ref(table, tok, allow_empty=False):
        if allow_empty and tok == "":
            return
        assert tok in by_token[table], f"{table} token {tok!r} missing"

    for s in t["scene"]:
        ref("log", s["log_token"])
        ref("sample", s["first_sample_token"])
        ref("sample", s["last_sample_token"])
    for s in t["sample"]:
        ref("scene", s["scene_token"])
        ref("sample", s["prev"], True)
        ref("sample", s["next"], True)
    for sd in t["sample_data"]:
        ref("sample", sd["sample_token"])
        ref("ego_pose", sd["ego_pose_token"])
        ref("calibrated_sensor", sd["calibrated_sensor_token"])
        ref("sample_data", sd["prev"], True)
        ref("sample_data", sd["next"], True)
        assert sd["fileformat"] == "pcd" and sd["width"] == 0 and sd["height"] == 0
        # A full sweep: 1,084 firings x 32 rings, every ring listed (no returns included).
        assert (root / sd["filename"]).stat().st_size == 1084 * 32 * 20
    for cs in t["calibrated_sensor"]:
        ref("sensor", cs["sensor_token"])
        assert cs["camera_intrinsic"] == []
    assert [(s["channel"], s["modality"]) for s in t["sensor"]] == [("LIDAR_TOP", "lidar")]
    for a in t["sample_annotation"]:
        ref("sample", a["sample_token"])
        ref("instance", a["instance_token"])
        ref("visibility", a["visibility_token"])
        for at in a["attribute_tokens"]:
            ref("attribute", at)
        ref("sample_annotation", a["prev"], True)
        ref("sample_annotation", a["next"], True)
    for i in t["instance"]:
        ref("category", i["category_token"])
        ref("sample_annotation", i["first_annotation_token"])
        ref("sample_annotation", i["last_annotation_token"])
    assert sorted(c["name"] for c in t["category"]) == sorted(NUSCENES_CATEGORIES)
    (m,) = t["map"]
    assert sorted(m["log_tokens"]) == sorted(by_token["log"]) and m["category"] == "semantic_prior"
    assert (root / m["filename"]).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads((root / "splits.json").read_text()) == {
        "train": ["synth-0000"],
        "val": [],
        "test": [],
    }
    assert summary["scenes"] == 1 and summary["sweeps"] == len(t["sample_data"])


def test_keyframes_at_2hz_sweeps_at_20hz_and_sweeps_point_to_the_next_keyframe(world):
    _, _, t = world
    (scene,) = t["scene"]
    assert scene["name"] == "synth-0000"
    # 2 s: keyframes at 0, 0.5, ..., 2.0 s and sweeps 0.05 s apart up to the last keyframe.
    assert scene["nbr_samples"] == 5 and len(t["sample"]) == 5 and len(t["sample_data"]) == 41
    samples = sorted(t["sample"], key=lambda s: s["timestamp"])
    assert np.all(np.diff([s["timestamp"] for s in samples]) == 500_000)
    assert samples[0]["token"] == scene["first_sample_token"] and samples[0]["prev"] == ""
    assert samples[-1]["token"] == scene["last_sample_token"] and samples[-1]["next"] == ""
    for a, b in zip(samples[:-1], samples[1:], strict=True):
        assert a["next"] == b["token"] and b["prev"] == a["token"]
    sweeps = sorted(t["sample_data"], key=lambda s: s["timestamp"])
    assert np.all(np.diff([s["timestamp"] for s in sweeps]) == 50_000)
    assert sweeps[0]["prev"] == "" and sweeps[-1]["next"] == ""
    for a, b in zip(sweeps[:-1], sweeps[1:], strict=True):
        assert a["next"] == b["token"] and b["prev"] == a["token"]
    stamps = np.array([s["timestamp"] for s in samples])
    ego = {e["token"]: e for e in t["ego_pose"]}
    for k, sd in enumerate(sweeps):
        assert sd["is_key_frame"] == (k % 10 == 0)
        assert ego[sd["ego_pose_token"]]["timestamp"] == sd["timestamp"]
        following = samples[int(np.searchsorted(stamps, sd["timestamp"]))]
        assert sd["sample_token"] == following["token"]
        folder = "samples" if sd["is_key_frame"] else "sweeps"
        assert sd["filename"] == (
            f"{folder}/LIDAR_TOP/synth-0000__LIDAR_TOP__{sd['timestamp']}.pcd.bin"
        )
        if sd["is_key_frame"]:
            assert sd["timestamp"] == following["timestamp"]
    # The ego drives at most an arterial's 16 m/s: at most 0.8 m between sweeps.
    xy = np.array([ego[sd["ego_pose_token"]]["translation"][:2] for sd in sweeps])
    assert np.max(np.linalg.norm(np.diff(xy, axis=0), axis=1)) <= 16.0 * 0.05 + 1e-6


def test_annotation_chains_classes_and_counts(world):
    _, _, t = world
    ann = {a["token"]: a for a in t["sample_annotation"]}
    sample = {s["token"]: s for s in t["sample"]}
    names = {c["token"]: c["name"] for c in t["category"]}
    for inst in t["instance"]:
        chain = [ann[inst["first_annotation_token"]]]
        assert chain[0]["prev"] == ""
        while chain[-1]["next"]:
            nxt = ann[chain[-1]["next"]]
            assert nxt["prev"] == chain[-1]["token"] and nxt["instance_token"] == inst["token"]
            # Consecutive keyframes, and at most 20 m/s x 0.5 s of motion between them.
            assert sample[chain[-1]["sample_token"]]["next"] == nxt["sample_token"]
            step = np.subtract(nxt["translation"], chain[-1]["translation"])[:2]
            assert np.linalg.norm(step) <= 10.0
            chain.append(nxt)
        assert chain[-1]["token"] == inst["last_annotation_token"]
        assert len(chain) == inst["nbr_annotations"]
        assert names[inst["category_token"]] in NUSCENES_CATEGORIES
    for a in t["sample_annotation"]:
        w, length, h = a["size"]
        assert 0.2 < w < 4 and 0.2 < length < 20 and 0.2 < h < 5
        assert abs(np.linalg.norm(a["rotation"]) - 1.0) < 1e-9
        assert a["num_lidar_pts"] >= 0 and a["num_radar_pts"] == 0
    per_key = np.bincount([list(sample).index(a["sample_token"]) for a in ann.values()])
    # nuScenes: about 35 per keyframe on average, busy keyframes well over 50.
    assert len(per_key) == 5 and np.all((per_key >= 20) & (per_key <= 65)), per_key
    inst_cat = {i["token"]: names[i["category_token"]] for i in t["instance"]}
    cats = [inst_cat[a["instance_token"]] for a in ann.values()]
    cars = sum(c == "vehicle.car" for c in cats)
    assert cars == max(cats.count(c) for c in set(cats))
    assert sum(c == "vehicle.bicycle" for c in cats) < cars / 5


def test_lidar_points_lie_in_the_annotated_boxes(world):
    root, _, t = world
    ego = {e["token"]: e for e in t["ego_pose"]}
    cal = {c["token"]: c for c in t["calibrated_sensor"]}
    key_sd = {sd["sample_token"]: sd for sd in t["sample_data"] if sd["is_key_frame"]}
    by_sample: dict[str, list[dict]] = {}
    for a in t["sample_annotation"]:
        by_sample.setdefault(a["sample_token"], []).append(a)

    def overlaps(a):  # boxes that may share returns (a group crossing through walkers)
        reach = np.hypot(*a["size"][:2]) / 2
        return any(b is not a and np.hypot(*np.subtract(a["translation"][:2],
                   b["translation"][:2])) < reach + np.hypot(*b["size"][:2]) / 2
                   for b in by_sample[a["sample_token"]])  # fmt: skip

    checked = 0
    for a in t["sample_annotation"]:
        if a["num_lidar_pts"] < 10 or overlaps(a):
            continue
        sd = key_sd[a["sample_token"]]
        c, e = cal[sd["calibrated_sensor_token"]], ego[sd["ego_pose_token"]]
        m = transform_matrix(e["translation"], e["rotation"]) @ transform_matrix(
            c["translation"], c["rotation"]
        )
        pts = transform_points(m, _load(root, sd).astype(np.float64))
        box = np.array(a["translation"] + a["size"] + a["rotation"])
        inside = int(points_in_box(pts, box).sum())
        # Returns of the object stay in its box (range noise is smaller than the margin); the
        # ground under a box on a slope may add a few.
        assert 0.9 * a["num_lidar_pts"] - 3 <= inside <= 1.5 * a["num_lidar_pts"] + 10, (a, inside)
        checked += 1
    assert checked >= 20


def test_ego_poses_align_static_structure_across_sweeps(world):
    """Moved through sensor->ego->global and back, a sweep 1 s earlier lands on the same walls."""
    root, _, t = world
    ego = {e["token"]: e for e in t["ego_pose"]}
    cal = {c["token"]: c for c in t["calibrated_sensor"]}
    sweeps = sorted(t["sample_data"], key=lambda sd: sd["timestamp"])

    def to_global(sd):
        c, e = cal[sd["calibrated_sensor_token"]], ego[sd["ego_pose_token"]]
        return transform_matrix(e["translation"], e["rotation"]) @ transform_matrix(
            c["translation"], c["rotation"]
        )

    def high_cells(p):  # 0.5 m BEV cells of returns above 0.5 m (walls, trees, poles)
        m = (p[:, 2] > 0.5) & (np.abs(p[:, 0]) < 40) & (np.abs(p[:, 1]) < 40)
        return set(map(tuple, np.floor(p[m, :2] / 0.5).astype(int)))

    now, past = sweeps[20], sweeps[0]
    moved = np.subtract(ego[now["ego_pose_token"]]["translation"],
                        ego[past["ego_pose_token"]]["translation"])  # fmt: skip
    assert np.linalg.norm(moved[:2]) > 1.0  # the ego drives in this scene
    m = np.linalg.inv(to_global(now)) @ to_global(past)
    cur = high_cells(_load(root, now))
    comp = high_cells(transform_points(m, _load(root, past)))
    raw = high_cells(_load(root, past))
    assert len(cur & comp) / len(cur) > 0.6
    assert len(cur & comp) > 2 * len(cur & raw)


def _sweep_stats(p: np.ndarray) -> dict[str, float]:
    r = np.hypot(p[:, 0], p[:, 1])
    idx, mask = Grid().cell_index(p)
    frac = np.histogram(r, [0, 10, 20, 32, 50, np.inf])[0] / len(p)
    near = (np.abs(p[:, 0]) < 1) & (np.abs(p[:, 1]) < 1)
    out = {
        "points": len(p),
        "z_p5": np.percentile(p[:, 2], 5),
        "z_p50": np.percentile(p[:, 2], 50),
        "z_p95": np.percentile(p[:, 2], 95),
        "occupied_voxels": len(np.unique(idx[mask], axis=0)),
        "near_ego_fraction": near.mean(),
        "intensity_mean": p[:, 3].mean(),
    }
    out.update({f"range_{b}": f for b, f in zip(("0_10", "10_20", "20_32", "32_50", "50_inf"),
                                                frac, strict=True)})  # fmt: skip
    return out


@pytest.mark.skipif(not REAL_SWEEP.exists(), reason="real nuScenes sample sweep not available")
def test_keyframe_sweeps_resemble_the_real_nuscenes_sweep(world):
    root, _, t = world
    real = _sweep_stats(np.fromfile(REAL_SWEEP, dtype=np.float32).reshape(-1, 5))
    keys = sorted((sd for sd in t["sample_data"] if sd["is_key_frame"]),
                  key=lambda sd: sd["timestamp"])  # fmt: skip
    synth = [_sweep_stats(_load(root, sd)) for sd in keys]
    for s in synth:
        assert abs(s["points"] / real["points"] - 1) <= 0.3
        assert abs(s["z_p50"] - real["z_p50"]) <= 0.4
        assert abs(s["z_p5"] - real["z_p5"]) <= 0.3
        for b in ("0_10", "10_20", "20_32", "32_50", "50_inf"):
            assert abs(s[f"range_{b}"] - real[f"range_{b}"]) <= 0.1, b
        assert abs(s["occupied_voxels"] / real["occupied_voxels"] - 1) <= 0.35
    p = _load(root, keys[0])
    assert np.all(p[:, 3] == np.round(p[:, 3])) and p[:, 3].min() >= 0 and p[:, 3].max() <= 255
    assert np.array_equal(np.bincount(p[:, 4].astype(int), minlength=32), np.full(32, 1084))


def test_same_seed_same_bytes_other_seed_other_world(tmp_path):
    runs = {}
    for name, seed in (("a", 3), ("b", 3), ("c", 4)):
        root = tmp_path / name
        generate_dataset(root, 1, seed=seed, duration_s=0.5, progress=False)
        sweep = sorted((root / "sweeps/LIDAR_TOP").iterdir())[3]
        tables = b"".join((root / VERSION / f"{t}.json").read_bytes() for t in TABLES)
        runs[name] = (sweep.name, sweep.read_bytes(), tables)
    assert runs["a"] == runs["b"]
    assert runs["a"][0] == runs["c"][0]  # same timestamps and names ...
    assert runs["a"][1] != runs["c"][1] and runs["a"][2] != runs["c"][2]  # ... other world


def test_split_names_by_fractions():
    names = [f"s{i}" for i in range(10)]
    # 7 / 1.5 / 1.5 -> floors 7, 1, 1; the leftover scene goes to val (first of the ties).
    assert split_names(names, (0.7, 0.15, 0.15)) == {
        "train": names[:7],
        "val": names[7:9],
        "test": names[9:],
    }
    # 3 scenes: 2.1 / 0.45 / 0.45 -> 3, 0, 0, then val and test each take one from train.
    assert {k: len(v) for k, v in split_names(names[:3], (0.7, 0.15, 0.15)).items()} == {
        "train": 1,
        "val": 1,
        "test": 1,
    }
    assert split_names(names[:1], (0.7, 0.15, 0.15)) == {"train": ["s0"], "val": [], "test": []}
    assert split_names(names[:4], (0.5, 0.5, 0.0))["test"] == []


@pytest.mark.parametrize(
    "kwargs, word",
    [
        ({"num_scenes": 0}, "num_scenes"),
        ({"num_scenes": 1, "duration_s": -1.0}, "duration_s"),
        ({"num_scenes": 1, "splits": (0.5, 0.2, 0.2)}, "splits"),
        ({"num_scenes": 1, "workers": 0}, "workers"),
    ],
)
def test_bad_arguments_are_refused_by_name(tmp_path, kwargs, word):
    with pytest.raises(ValueError, match=word):
        generate_dataset(tmp_path, progress=False, **kwargs)


# --- terrain, labelling noise, behaviour, class mix -------------------------------------------


def _straight_road(length: float = 200.0):
    from motionnet_pl.data.synth.world import Road

    s = np.arange(-length, length + 0.5, 0.5)
    return Road(s, s.copy(), np.zeros_like(s), np.zeros_like(s), intersections=[(50.0, 1)])


def test_street_profile_crown_kerb_sidewalk_ramp_and_opening_by_hand():
    from motionnet_pl.data.synth.terrain import StreetProfile

    p = StreetProfile(crown=0.02, kerb_d=9.8, kerb_height=0.15, sidewalk_rise=0.015,
                      sidewalk_end=13.8, yard_rise=0.5, yard_start=15.0, yard_ramp=3.0)  # fmt: skip
    s = np.zeros(6)
    d = np.array([0.0, -5.0, 9.7, 10.8, 16.5, -30.0])
    gutter = -0.02 * 9.8
    expected = [0.0, -0.1, -0.02 * 9.7, gutter + 0.15 + 0.015, gutter + 0.15 + 0.015 * 6.7 + 0.25,
                gutter + 0.15 + 0.015 * 13.8 + 0.5]  # fmt: skip
    np.testing.assert_allclose(p.height(s, d, np.zeros((0, 2)), []), expected, atol=1e-12)
    # A driveway at s = 0 on the left sinks the kerb there, not on the right or 5 m on.
    ramps = np.array([[0.0, 1.0]])
    h = p.height(np.array([0.0, 0.0, 5.0]), np.array([10.8, -10.8, 10.8]), ramps, [])
    np.testing.assert_allclose(h, [gutter + 0.015, gutter + 0.165, gutter + 0.165], atol=1e-12)
    # In a side-street opening on the left the road surface goes on at gutter level.
    h = p.height(np.array([50.0, 50.0]), np.array([12.0, -12.0]), np.zeros((0, 2)),
                 [(50.0, 1, 8.0)])  # fmt: skip
    np.testing.assert_allclose(h, [gutter, gutter + 0.15 + 0.015 * 2.2], atol=1e-12)


def test_terrain_raster_follows_the_street_profile_of_a_straight_road():
    from motionnet_pl.data.synth.terrain import make_terrain

    road = _straight_road()
    t = make_terrain(np.random.default_rng(0), road, 16.0, 9.8, 13.8, max_slope=0.0)
    assert 0.015 <= t.street.crown <= 0.03 and 0.10 <= t.street.kerb_height <= 0.20
    # On this road x = s and y = d; cell centres lie on multiples of 0.25 m from x0, y0.
    x = t.x0 + 0.25 * np.array([800, 800, 800, 800, 801])
    y = t.y0 + 0.25 * np.round((np.array([0.0, -5.0, -12.0, -30.0, 12.0]) - t.y0) / 0.25)
    want = t.street.height(x, y, t.ramps, [(50.0, 1, 8.0)])
    np.testing.assert_allclose(t.height(x, y), want, atol=1e-6)
    assert want[0] == 0.0 and want[3] > want[2]  # crown at the centre, yards above the walk
    # Between two cell centres the height is their mean (bilinear, continuous).
    mid = t.height(x[:1] + 0.125, y[2:3])[0]
    assert mid == pytest.approx(np.mean(t.height(x[[0, 4]], y[[2, 2]])), abs=1e-6)


def test_ground_under_the_sensor_varies_and_sweeps_reach_below_a_flat_road(world):
    root, _, t = world
    poses = np.array([e["translation"] for e in t["ego_pose"]])
    assert np.ptp(poses[:, 2]) > 0.01  # the ego drives over rolling ground
    keys = [sd for sd in t["sample_data"] if sd["is_key_frame"]]
    lowest = min(float(_load(root, sd)[:, 2].min()) for sd in keys)
    assert lowest < -2.3  # ground falling away from the car (a flat road stops at -1.84 m)


def test_jitter_boxes_noise_is_centimetres_and_sizes_stay_per_instance():
    from motionnet_pl.data.geometry import yaw_to_quat
    from motionnet_pl.data.synth.config import AnnotationJitter
    from motionnet_pl.data.synth.writer import jitter_boxes

    n = 4000
    yaw = np.full(n, 0.3)
    boxes = np.tile(np.r_[10.0, 5.0, 1.0, 2.0, 4.5, 1.6, yaw_to_quat(0.3)], (n, 1))
    jit = AnnotationJitter(xy=0.04, z=0.02, yaw=0.4, size=0.005, instance_size=0.02)
    out = jitter_boxes(np.random.default_rng(0), boxes, yaw, jit)
    assert np.std(out[:, 0]) == pytest.approx(0.04, rel=0.1)
    assert np.std(out[:, 2]) == pytest.approx(0.02, rel=0.1)
    out_yaw = 2 * np.arctan2(out[:, 9], out[:, 6])
    assert np.degrees(np.std(out_yaw)) == pytest.approx(0.4, rel=0.1)
    # One labeller size per track (within 0.5 % per keyframe): relative spread ~0.005.
    assert np.std(out[:, 4] / np.mean(out[:, 4])) == pytest.approx(0.005, rel=0.15)
    off = jitter_boxes(np.random.default_rng(0), boxes, yaw, AnnotationJitter(enabled=False))
    assert np.array_equal(off, boxes)


def test_annotation_jitter_switch_gives_zero_steps_only_when_off(tmp_path):
    from motionnet_pl.data.stats import annotation_stats

    shares = {}
    for jitter in (True, False):
        root = tmp_path / str(jitter)
        generate_dataset(root, 1, seed=2, duration_s=1.0, progress=False,
                         world={"annotation_jitter": jitter})  # fmt: skip
        from motionnet_pl.data.nuscenes import NuScenesReader

        shares[jitter] = annotation_stats(NuScenesReader(root))
    assert shares[True]["zero_step_share"] == 0.0
    assert shares[True]["constant_size_share"] == 0.0
    # Without jitter, parked cars, cones and standing people do not move at all.
    assert shares[False]["zero_step_share"] > 0.3
    assert shares[False]["constant_size_share"] == 1.0


def _scene_categories(world_cfg, seed=0):
    from motionnet_pl.data.synth.config import WorldConfig
    from motionnet_pl.data.synth.world import simulate_scene

    scene = simulate_scene(np.random.default_rng(seed), 10.0, WorldConfig.from_dict(world_cfg))
    return scene, scene.agents.category


@pytest.fixture(scope="module")
def scenes():
    """Two simulated 16 s scenes (no LiDAR): seed 6 waits at a red light, seed 7 turns right."""
    from motionnet_pl.data.synth.world import simulate_scene

    return [simulate_scene(np.random.default_rng(seed), 16.0) for seed in (6, 7)]


def _moving_vehicles(scene) -> np.ndarray:
    a = scene.agents
    cars = [c.startswith("vehicle.") and c != "vehicle.bicycle" for c in a.category]
    return np.nonzero(np.array(cars) & ~a.parked)[0]


def test_traffic_stops_at_red_lines_queues_and_turns(scenes):
    from motionnet_pl.data.synth.traffic import STOP_LINE
    from motionnet_pl.data.synth.world import DT, LANES

    at_line = queued = turning = creeping = 0
    for scene in scenes:
        a, cars = scene.agents, _moving_vehicles(scene)
        # Standing with the front at a signal's stop line: only while that light is red (or
        # in the second after it turns green, before the driver moves off).
        for s_int, red in scene.meta["signals"]:
            for d, direction in LANES:
                for i in cars:
                    x, y, _ = scene.road.pose(s_int - direction * (STOP_LINE + a.size[i, 1] / 2), d)
                    there = (np.hypot(a.x[i] - x, a.y[i] - y) < 0.6) & (a.speed[i] == 0.0)
                    if there.sum() * DT >= 2.0:
                        at_line += 1
                        recent = [red[max(k - 20, 0) : k + 1].any() for k in np.nonzero(there)[0]]
                        assert all(recent)
        # Queued: standing nose to tail behind another standing vehicle of the lane, at no
        # less than the followers' minimum gap.
        for k in range(0, a.x.shape[1], 20):
            still = cars[a.speed[cars, k] == 0.0]
            for i in still:
                for j in still[still != i]:
                    along = (a.x[j, k] - a.x[i, k]) * np.cos(a.yaw[i, k]) + (
                        a.y[j, k] - a.y[i, k]) * np.sin(a.yaw[i, k])  # fmt: skip
                    gap = along - (a.size[i, 1] + a.size[j, 1]) / 2
                    side = np.hypot(a.x[j, k] - a.x[i, k], a.y[j, k] - a.y[i, k]) ** 2 - along**2
                    if 0 < along and side < 0.5**2 and np.cos(a.yaw[i, k] - a.yaw[j, k]) > 0.99:
                        assert gap >= 1.0 - 1e-6
                        queued += gap < 3.0
        rate = np.abs(np.diff(np.unwrap(a.yaw[cars], axis=1), axis=1)) / DT
        turning += int(np.sum(rate.max(axis=1) > 0.4))  # 4 m/s on 6.5 m: 0.6 rad/s
        creeping += int(np.sum((a.speed[cars] > 0.0) & (a.speed[cars] < 1.0)))
    assert at_line > 0 and queued > 0 and turning > 0 and creeping > 0


def test_the_ego_accelerates_brakes_stops_and_turns_right_by_a_right_angle(scenes):
    from motionnet_pl.data.synth.world import DT, LANES

    acc = np.concatenate([np.diff(s.ego_speed) / DT for s in scenes])
    assert acc.max() > 0.5 and acc.min() < -1.0
    assert any(np.sum(s.ego_speed == 0.0) * DT >= 1.0 for s in scenes)
    turned = scenes[1]
    p_turn = turned.meta["ego_turn"]
    assert np.isfinite(p_turn)
    # At the start the ego heads along the road; at the end, through the corner, the road's
    # heading where the arc began minus 90 degrees (a right turn).
    _, _, h0 = turned.road.pose(0.0, LANES[1][0])
    _, _, h_turn = turned.road.pose(p_turn, LANES[1][0])
    assert np.cos(turned.ego_yaw[0] - h0) == pytest.approx(1.0)
    assert np.angle(np.exp(1j * (turned.ego_yaw[-1] - h_turn))) == pytest.approx(-np.pi / 2)


def test_scenes_hold_cyclists_moving_others_standing_groups_and_crossings(scenes):
    from motionnet_pl.data.classes import OTHERS, category_to_class

    counts = {"cyclists": 0, "moving_others": 0, "standing_in_groups": 0, "crossing": 0}
    for scene in scenes:
        a = scene.agents
        moved = np.hypot(a.x[:, -1] - a.x[:, 0], a.y[:, -1] - a.y[:, 0])
        for i, c in enumerate(a.category):
            counts["cyclists"] += c == "vehicle.bicycle" and moved[i] > 5.0
            counts["moving_others"] += category_to_class(c) == OTHERS and moved[i] > 5.0
        ped = np.array([c.startswith("human.pedestrian") for c in a.category])
        # Standing: never farther than half a metre from the first place (people sway).
        wander = np.hypot(a.x - a.x[:, :1], a.y - a.y[:, :1]).max(axis=1)
        still = np.nonzero(ped & (wander < 0.5))[0]
        xy = np.stack([a.x[still, 0], a.y[still, 0]], axis=1)
        dist = np.linalg.norm(xy[:, None] - xy[None], axis=2) + np.eye(len(still)) * 1e9
        counts["standing_in_groups"] += int(np.sum(dist.min(axis=1) < 1.8))
        # Crossing: waiting at the kerb first, then walking.
        counts["crossing"] += int(
            np.sum(ped & (a.speed[:, 0] == 0.0) & (a.speed.max(axis=1) > 0.8))
        )
    assert all(v > 0 for v in counts.values()), counts


def test_class_mix_raises_and_removes_categories():
    _, base = _scene_categories(None)
    _, more = _scene_categories({"class_mix": {"vehicle.bicycle": 4.0}})
    _, none = _scene_categories({"class_mix": {"vehicle.bicycle": 0.0}})
    assert more.count("vehicle.bicycle") > 2 * max(base.count("vehicle.bicycle"), 1)
    assert none.count("vehicle.bicycle") == 0


@pytest.mark.parametrize(
    "world, word",
    [
        ({"class_mix": {"vehicle.spaceship": 1.0}}, "vehicle.spaceship"),
        ({"class_mix": {"vehicle.bicycle": -1.0}}, "vehicle.bicycle"),
        ({"colour": "red"}, "colour"),
        ({"annotation_jitter": {"xy_cm": 3}}, "xy_cm"),
    ],
)
def test_bad_world_settings_are_refused_by_name_before_anything_is_written(tmp_path, world, word):
    with pytest.raises(ValueError, match=word):
        generate_dataset(tmp_path / "w", 1, duration_s=0.5, progress=False, world=world)
    assert not (tmp_path / "w").exists()
