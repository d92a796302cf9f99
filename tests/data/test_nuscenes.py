"""Tests of the nuScenes-format reader, on real .pcd.bin files and the hand-built mini dataset."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from motionnet_pl.data.classes import OTHERS, PEDESTRIAN, VEHICLE, UnknownCategoryError
from motionnet_pl.data.nuscenes import (
    NuScenesFormatError,
    NuScenesReader,
    NuScenesValueError,
    PointCloudError,
    drop_close,
    read_pcd_bin,
)
from tests.fixtures.mini_nuscenes import T0, MiniNuScenes, write_mini_nuscenes

SAMPLES = Path(__file__).resolve().parents[2].parent / "shared/data/nuscenes_samples"
LIDAR = SAMPLES / "samples/LIDAR_TOP"
FULL_SWEEP = LIDAR / "n015-2018-07-24-11-22-45+0800__LIDAR_TOP__1532402927647951.pcd.bin"
FIXTURE_SAMPLE = LIDAR / "n015-2018-08-02-17-16-37+0800__LIDAR_TOP__1533201470948018.pcd.bin"
FIXTURE_SWEEP = (
    SAMPLES / "sweeps/LIDAR_TOP/n015-2018-08-02-17-16-37+0800__LIDAR_TOP__1533201470898274.pcd.bin"
)
needs_samples = pytest.mark.skipif(not FULL_SWEEP.is_file(), reason=f"{SAMPLES} not present")


def yaw_q(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def box(centre, size, yaw) -> np.ndarray:
    return np.concatenate([centre, size, yaw_q(yaw)])


# --- real files --------------------------------------------------------------------------------


@needs_samples
def test_full_real_sweep():
    points, dropped = read_pcd_bin(FULL_SWEEP)
    assert dropped == 0
    assert points.shape == (34_688, 5) and points.dtype == np.float32
    ring = points[:, 4]
    np.testing.assert_array_equal(np.bincount(ring.astype(int), minlength=32), [1084] * 32)
    # Every firing lists rings 0..31 in order (README of the sample set).
    np.testing.assert_array_equal(ring.reshape(-1, 32), np.tile(np.arange(32), (1084, 1)))
    assert len(points) - len(drop_close(points, 1.0)) == 8_274
    assert len(drop_close(points, None)) == len(points)


@needs_samples
def test_real_fixtures_identical_and_all_files_readable():
    a, _ = read_pcd_bin(FIXTURE_SAMPLE)
    b, _ = read_pcd_bin(FIXTURE_SWEEP)
    assert a.shape == (100, 5)
    assert FIXTURE_SAMPLE.read_bytes() == FIXTURE_SWEEP.read_bytes()
    np.testing.assert_array_equal(a, b)
    files = sorted(SAMPLES.rglob("*.pcd.bin"))
    assert len(files) == 5
    for path in files:
        points, _ = read_pcd_bin(path)
        assert path.stat().st_size % 20 == 0
        assert points.shape == (path.stat().st_size // 20, 5)
        assert np.all((points[:, 4] >= 0) & (points[:, 4] <= 31))


@needs_samples
def test_against_devkit():
    lidar = pytest.importorskip("nuscenes.utils.data_classes")
    ours, _ = read_pcd_bin(FULL_SWEEP)
    theirs = lidar.LidarPointCloud.from_file(str(FULL_SWEEP)).points  # [4, N]
    np.testing.assert_array_equal(ours[:, :4], theirs.T)


# --- the mini dataset: tables, sweeps, conventions ---------------------------------------------


@pytest.fixture
def reader(mini_nuscenes: MiniNuScenes) -> NuScenesReader:
    return NuScenesReader(mini_nuscenes.root)


def test_version_and_scenes(mini_nuscenes, reader):
    assert reader.version == "v1.0-mini"
    assert [s["name"] for s in reader.scenes] == ["scene-0001"]
    assert reader.scene_by_name("scene-0001")["token"] == mini_nuscenes.scene_token
    assert reader.get("sensor", "sensor-lidar")["channel"] == "LIDAR_TOP"
    with pytest.raises(NuScenesFormatError, match="scene-9999"):
        reader.scene_by_name("scene-9999")


def test_sweep_chain_order_and_count(mini_nuscenes, reader):
    sweeps = reader.lidar_sweeps(mini_nuscenes.scene_token)
    # 2 sweeps before the first keyframe + 21 from t = 0 to 1 s at 20 Hz; cameras excluded.
    assert [sd["token"] for sd in sweeps] == mini_nuscenes.lidar_tokens
    assert len(sweeps) == 23
    times = np.array([sd["timestamp"] for sd in sweeps])
    np.testing.assert_array_equal(times, T0 + 50_000 * np.arange(-2, 21))
    assert [i for i, sd in enumerate(sweeps) if sd["is_key_frame"]] == [2, 12, 22]
    for sd in sweeps:
        assert reader.get("sample_data", sd["prev"] or sd["token"])["timestamp"] <= sd["timestamp"]


def test_sweep_sample_token_convention(mini_nuscenes, reader):
    sweeps = reader.lidar_sweeps(mini_nuscenes.scene_token)
    owner = [sd["sample_token"] for sd in sweeps]
    assert owner == ["sample-0"] * 3 + ["sample-1"] * 10 + ["sample-2"] * 10
    for sd in sweeps:
        sample_time = reader.get("sample", sd["sample_token"])["timestamp"]
        if sd["is_key_frame"]:
            assert sample_time == sd["timestamp"]
        else:
            # the keyframe that FOLLOWS the sweep, less than 0.5 s later
            assert 0 < sample_time - sd["timestamp"] < 500_000


def test_annotation_indices(reader):
    assert [a["token"] for a in reader.sample_annotations("sample-1")] == [
        "ann-inst-car-1",
        "ann-inst-ped-1",
        "ann-inst-barrier-1",
    ]
    assert [a["sample_token"] for a in reader.instance_annotations("inst-car")] == [
        "sample-0",
        "sample-1",
        "sample-2",
    ]


def test_sensor_to_global(mini_nuscenes, reader):
    # Sweep k=0: ego at the origin, LiDAR at (1, 0, 2) turned +90 deg about z.
    expected = np.array([[0, -1, 0, 1], [1, 0, 0, 0], [0, 0, 1, 2], [0, 0, 0, 1]], dtype=float)
    np.testing.assert_allclose(
        reader.sensor_to_global(mini_nuscenes.lidar_token(0)), expected, atol=1e-12
    )


# --- points: compensation and the close-point filter --------------------------------------------


def test_static_point_lands_on_itself_after_compensation(mini_nuscenes, reader):
    ref = mini_nuscenes.lidar_token(0)
    # World point (11, 5, 2): minus the LiDAR's (1, 0, 2) -> (10, 5, 0), turned by -90 deg.
    expected = np.array([5.0, -10.0, 0.0])
    for k in (0, 4, 13, 20):
        moved = reader.points_in_frame(mini_nuscenes.lidar_token(k), ref)
        np.testing.assert_allclose(moved[0, :3], expected, atol=1e-4)
        assert moved[0, 3] == 0 and moved[0, 4] == 0  # intensity and ring travel untouched
    raw = reader.points_in_frame(mini_nuscenes.lidar_token(13), ref, compensate=False)
    assert np.linalg.norm(raw[0, :3] - expected) > 1.0


def test_compensation_into_a_moved_reference(mini_nuscenes, reader):
    ref = mini_nuscenes.lidar_token(20)  # ego at (10, 0, 0), yaw 0.2 rad
    c, s = np.cos(0.2), np.sin(0.2)
    gx, gy, gz = 11.0 - 10.0, 5.0, 2.0
    ex, ey, ez = c * gx + s * gy - 1.0, -s * gx + c * gy, gz - 2.0
    expected = np.array([ey, -ex, ez])
    for k in (-2, 7, 20):
        moved = reader.points_in_frame(mini_nuscenes.lidar_token(k), ref)
        np.testing.assert_allclose(moved[0, :3], expected, atol=1e-4)


def test_close_point_removal(mini_nuscenes, reader):
    k0, k4 = mini_nuscenes.lidar_token(0), mini_nuscenes.lidar_token(4)
    kept = reader.points_in_frame(k0, k0)
    # Rows 1 (0.5, -0.5) and 4 (-0.999, 0.999) are in the square; row 3 sits on x = 1 (kept).
    np.testing.assert_array_equal(kept[:, 4], [0, 2, 3])
    assert len(reader.points_in_frame(k0, k0, remove_close=None)) == 5
    assert len(reader.points_in_frame(k0, k0, remove_close=0)) == 5
    assert len(reader.points_in_frame(k4, k0, compensate=False)) == 3
    # After the move into k0's frame the ego has shifted them about 2 m along -y: all kept.
    assert len(reader.points_in_frame(k4, k0)) == 5


# --- boxes ------------------------------------------------------------------------------------


def test_boxes_interpolated_between_keyframes(mini_nuscenes, reader):
    # k=4: t = 0.2 s, sample K1 (0.5 s), prev K0 (0 s): fraction 0.4.
    boxes = reader.boxes_at(mini_nuscenes.lidar_token(4))
    assert list(boxes) == ["inst-car", "inst-ped", "inst-barrier"]
    # car: centre (10,0,.5) -> (15,2,.5), yaw 0 -> pi/2; size of the K1 annotation.
    np.testing.assert_allclose(boxes["inst-car"], box([12, 0.8, 0.5], [2.2, 4.4, 1.6], 0.2 * np.pi))
    # pedestrian: not annotated in K0 -> its K1 annotation as is.
    np.testing.assert_array_equal(boxes["inst-ped"], box([5, -3, 0.9], [0.6, 0.7, 1.8], 0.0))
    np.testing.assert_allclose(boxes["inst-barrier"], box([0, 8, 0.5], [0.5, 2, 1], 0.0))


def test_boxes_missing_in_owning_keyframe(mini_nuscenes, reader):
    # k=14: t = 0.7 s, sample K2, prev K1, fraction 0.4; the barrier is in K1 but not in K2.
    boxes = reader.boxes_at(mini_nuscenes.lidar_token(14))
    assert set(boxes) == {"inst-car", "inst-ped"}
    np.testing.assert_allclose(boxes["inst-car"], box([17, 2.8, 0.5], [2.2, 4.4, 1.6], np.pi / 2))
    np.testing.assert_allclose(
        boxes["inst-ped"], box([5.4, -3, 0.9], [0.6, 0.7, 1.8], -0.2 * np.pi)
    )


def test_boxes_at_keyframe_and_before_first(mini_nuscenes, reader):
    at_k1 = reader.boxes_at(mini_nuscenes.lidar_token(10))
    for ann in reader.sample_annotations("sample-1"):
        expected = np.array(ann["translation"] + ann["size"] + ann["rotation"])
        np.testing.assert_array_equal(at_k1[ann["instance_token"]], expected)
    # Before the first keyframe: sample K0 has no prev, so its annotations as they are.
    early = reader.boxes_at(mini_nuscenes.lidar_token(-2))
    assert set(early) == {"inst-car", "inst-barrier"}
    np.testing.assert_allclose(early["inst-car"], box([10, 0, 0.5], [2, 4, 1.5], 0.0))


@pytest.mark.parametrize(
    ("timestamp", "centre", "yaw"),
    [(T0 - 100_000, [10, 0, 0.5], 0.0), (T0 + 600_000, [15, 2, 0.5], np.pi / 2)],
)
def test_box_time_fraction_clamped(mini_nuscenes, timestamp, centre, yaw):
    records = mini_nuscenes.load_table("sample_data")
    for rec in records:
        if rec["token"] == mini_nuscenes.lidar_token(4):
            rec["timestamp"] = timestamp
    mini_nuscenes.save_table("sample_data", records)
    boxes = NuScenesReader(mini_nuscenes.root).boxes_at(mini_nuscenes.lidar_token(4))
    np.testing.assert_allclose(boxes["inst-car"], box(centre, [2.2, 4.4, 1.6], yaw), atol=1e-12)


def test_instance_class(mini_nuscenes, reader):
    assert reader.instance_class("inst-car") == VEHICLE
    assert reader.instance_class("inst-ped") == PEDESTRIAN
    assert reader.instance_class("inst-barrier") == OTHERS


def test_unknown_category(mini_nuscenes):
    cats = mini_nuscenes.load_table("category")
    for c in cats:
        if c["name"] == "movable_object.barrier":
            c["name"] = "movable_object.mystery"
    mini_nuscenes.save_table("category", cats)
    with pytest.raises(UnknownCategoryError, match=r"inst-barrier.*movable_object\.mystery") as err:
        NuScenesReader(mini_nuscenes.root).instance_class("inst-barrier")
    # The message names the switch as a config key and a CLI flag.
    assert "data.strict_categories=false" in str(err.value)
    assert "--no-strict-categories" in str(err.value)
    lenient = NuScenesReader(mini_nuscenes.root, strict_categories=False)
    assert lenient.instance_class("inst-barrier") == OTHERS


# --- bad input --------------------------------------------------------------------------------


def test_missing_root_and_version(tmp_path, mini_nuscenes):
    with pytest.raises(NuScenesFormatError, match="nowhere"):
        NuScenesReader(tmp_path / "nowhere")
    with pytest.raises(NuScenesFormatError, match="v1.0-trainval"):
        NuScenesReader(mini_nuscenes.root, version="v1.0-trainval")
    (tmp_path / "empty").mkdir()
    with pytest.raises(NuScenesFormatError, match="no v1.0"):
        NuScenesReader(tmp_path / "empty")


def test_version_preference(tmp_path):
    write_mini_nuscenes(tmp_path, version="v1.0-test")
    write_mini_nuscenes(tmp_path, version="v1.0-mini")
    assert NuScenesReader(tmp_path).version == "v1.0-mini"
    assert NuScenesReader(tmp_path, version="v1.0-test").version == "v1.0-test"
    write_mini_nuscenes(tmp_path, version="v1.0-trainval")
    assert NuScenesReader(tmp_path).version == "v1.0-trainval"


def test_missing_table(mini_nuscenes):
    mini_nuscenes.table_path("visibility").unlink()
    with pytest.raises(NuScenesFormatError, match=r"'visibility'.*visibility\.json"):
        NuScenesReader(mini_nuscenes.root)


def test_broken_json(mini_nuscenes):
    mini_nuscenes.table_path("ego_pose").write_text('[{"token": "a",\n "timestamp": }]')
    with pytest.raises(NuScenesFormatError, match=r"ego_pose\.json.*line 2 column 15"):
        NuScenesReader(mini_nuscenes.root)


def test_table_not_a_list_of_records(mini_nuscenes):
    mini_nuscenes.table_path("log").write_text('{"token": "log-0"}')
    with pytest.raises(NuScenesFormatError, match=r"log\.json.*list"):
        NuScenesReader(mini_nuscenes.root)
    mini_nuscenes.table_path("log").write_text('[{"name": "x"}]')
    with pytest.raises(NuScenesFormatError, match=r"log\.json.*record 0.*token"):
        NuScenesReader(mini_nuscenes.root)


@pytest.mark.parametrize(
    ("table", "field"),
    [("sample_data", "ego_pose_token"), ("sample_annotation", "instance_token")],
)
def test_dangling_token(mini_nuscenes, table, field):
    records = mini_nuscenes.load_table(table)
    records[1][field] = "deadbeef"
    mini_nuscenes.save_table(table, records)
    with pytest.raises(
        NuScenesFormatError, match=rf"'{table}'.*{records[1]['token']}.*'{field}'.*deadbeef"
    ):
        NuScenesReader(mini_nuscenes.root)


def test_get_missing_token(reader):
    with pytest.raises(NuScenesFormatError, match=r"'ego_pose'.*'nope'"):
        reader.get("ego_pose", "nope")
    with pytest.raises(NuScenesFormatError, match="no_such_table"):
        reader.get("no_such_table", "x")


def test_scene_without_lidar(mini_nuscenes):
    sensors = mini_nuscenes.load_table("sensor")
    for s in sensors:
        if s["channel"] == "LIDAR_TOP":
            s["channel"] = "LIDAR_FRONT"
    mini_nuscenes.save_table("sensor", sensors)
    reader = NuScenesReader(mini_nuscenes.root)
    with pytest.raises(NuScenesFormatError, match=r"scene-0001.*LIDAR_TOP"):
        reader.lidar_sweeps(mini_nuscenes.scene_token)


def _sweep_path(reader: NuScenesReader, token: str) -> Path:
    return reader.root / reader.get("sample_data", token)["filename"]


def test_bad_point_files(mini_nuscenes, reader):
    token = mini_nuscenes.lidar_token(4)
    path = _sweep_path(reader, token)
    good = path.read_bytes()

    path.write_bytes(good + b"\x00\x00\x00")
    with pytest.raises(PointCloudError, match=rf"{path.name}.*103 bytes.*multiple of 20"):
        reader.load_points(token)

    path.write_bytes(b"")
    with pytest.raises(PointCloudError, match=rf"{path.name}.*no \(finite\) points"):
        reader.load_points(token)
    assert NuScenesReader(mini_nuscenes.root, allow_empty=True).load_points(token).shape == (0, 5)

    path.unlink()
    with pytest.raises(PointCloudError, match=rf"{path.name} does not exist"):
        reader.points_in_frame(token, mini_nuscenes.lidar_token(0))


def test_non_finite_points(mini_nuscenes, reader):
    token = mini_nuscenes.lidar_token(4)
    path = _sweep_path(reader, token)
    points = np.fromfile(path, dtype="<f4").reshape(-1, 5)
    points[2, 1] = np.nan
    points[3, 3] = np.inf
    points.tofile(path)
    with pytest.raises(PointCloudError, match=rf"{path.name}.*2 rows with NaN/inf.*row 2"):
        reader.load_points(token)
    lenient = NuScenesReader(mini_nuscenes.root, nan_policy="drop")
    kept = lenient.load_points(token)
    np.testing.assert_array_equal(kept[:, 4], [0, 1, 4])
    assert lenient.dropped_nonfinite == {reader.get("sample_data", token)["filename"]: 2}
    with pytest.raises(ValueError, match="nan_policy"):
        NuScenesReader(mini_nuscenes.root, nan_policy="keep")


def test_reader_accepts_record_or_token(mini_nuscenes, reader):
    token = mini_nuscenes.lidar_token(4)
    record = reader.get("sample_data", token)
    np.testing.assert_array_equal(reader.load_points(token), reader.load_points(record))


def test_fixture_tables_are_all_json_lists(mini_nuscenes):
    folder = mini_nuscenes.root / mini_nuscenes.version
    assert len(list(folder.glob("*.json"))) == 13
    for path in folder.glob("*.json"):
        assert isinstance(json.loads(path.read_text()), list)


# --- non-finite and degenerate values, paths outside the root (issue 20) -----------------------


def _edit(mini: MiniNuScenes, table: str, token: str, field: str, value) -> None:
    records = mini.load_table(table)
    next(r for r in records if r["token"] == token)[field] = value
    mini.save_table(table, records)


@pytest.mark.parametrize(
    ("table", "token", "field", "value", "expected"),
    [
        ("ego_pose", "ego-lidar-11", "translation", [float("nan"), 0.0, 0.0], "3 finite floats"),
        ("ego_pose", "ego-lidar-11", "rotation", [0.0, 0.0, 0.0, 0.0], "a non-zero quaternion"),
        ("calibrated_sensor", "cs-lidar", "rotation", [1.0, float("inf"), 0, 0], "4 finite"),
    ],
)
def test_a_non_finite_or_zero_pose_is_named(mini_nuscenes, table, token, field, value, expected):
    _edit(mini_nuscenes, table, token, field, value)
    reader = NuScenesReader(mini_nuscenes.root)  # the rest of the dataset still opens
    with pytest.raises(NuScenesValueError) as err:
        reader.sensor_to_global(mini_nuscenes.lidar_token(9))  # sweep index 11
    text = str(err.value)
    assert text.startswith(f"table {table!r} record {token}: field {field!r} is ")
    assert expected in text
    # A pose of the wrong form is a format error, not a value error.
    _edit(mini_nuscenes, table, token, field, [1.0, 2.0])
    with pytest.raises(NuScenesFormatError, match=f"field {field!r} is \\[1.0, 2.0\\], expected"):
        NuScenesReader(mini_nuscenes.root).sensor_to_global(mini_nuscenes.lidar_token(9))


@pytest.mark.parametrize(
    ("field", "value", "expected"),
    [
        ("size", [2.0, 0.0, 1.5], "3 finite sizes > 0 (w, l, h, metres)"),
        ("size", [2.0, -4.0, 1.5], "3 finite sizes > 0 (w, l, h, metres)"),
        ("rotation", [0.0, 0.0, 0.0, 0.0], "a non-zero quaternion of 4 finite floats (w, x, y, z)"),
        ("translation", [10.0, float("nan"), 0.5], "3 finite floats (metres)"),
    ],
)
def test_a_degenerate_box_is_named_where_it_is_used(mini_nuscenes, field, value, expected):
    # inst-car's K0 annotation: used by keyframe 0 (and interpolated into sweeps 1..9).
    _edit(mini_nuscenes, "sample_annotation", "ann-inst-car-0", field, value)
    reader = NuScenesReader(mini_nuscenes.root)
    for k in (0, 5):
        with pytest.raises(NuScenesValueError) as err:
            reader.boxes_at(mini_nuscenes.lidar_token(k))
        assert str(err.value) == (
            f"table 'sample_annotation' record ann-inst-car-0: field {field!r} is "
            f"{[float(v) for v in value]}, expected {expected}"
        )
    # Keyframe 2's boxes do not involve that annotation: still served.
    assert set(reader.boxes_at(mini_nuscenes.lidar_token(20))) == {"inst-car", "inst-ped"}


@pytest.mark.parametrize("name", ["/abs/outside.pcd.bin", "samples/../../outside.pcd.bin", ""])
def test_a_file_name_outside_the_root_is_refused(mini_nuscenes, name):
    outside = mini_nuscenes.root.parent / "outside.pcd.bin"
    np.zeros((3, 5), "<f4").tofile(outside)  # readable: a reader that escaped would succeed
    token = mini_nuscenes.lidar_token(4)
    name = name.replace("/abs", str(mini_nuscenes.root.parent))
    _edit(mini_nuscenes, "sample_data", token, "filename", name)
    with pytest.raises(NuScenesFormatError) as err:
        NuScenesReader(mini_nuscenes.root).load_points(token)
    assert str(err.value).startswith(
        f"table 'sample_data' record {token}: field 'filename' = {name!r} is not a relative "
        f"path inside the dataset root {mini_nuscenes.root}"
    )
