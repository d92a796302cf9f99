"""Sweep synchronisation: the sync setting, pose errors, ICP against known and recorded poses."""

from __future__ import annotations

import numpy as np
import pytest

from motionnet_pl.data.cache_index import build_config
from motionnet_pl.data.clips import ClipSettings
from motionnet_pl.data.geometry import transform_points
from motionnet_pl.data.grid import Grid
from motionnet_pl.data.nuscenes import NuScenesReader
from motionnet_pl.data.preprocess import preprocess
from motionnet_pl.data.sync import pose_error, register, relative_gt, resolve_sync
from motionnet_pl.data.synth import generate_dataset

GRID = Grid(x_range=(-8.0, 8.0), y_range=(-8.0, 8.0))


def _rigid(yaw_deg: float, t) -> np.ndarray:
    a = np.radians(yaw_deg)
    m = np.eye(4)
    m[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    m[:3, 3] = t
    return m


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    path = tmp_path_factory.mktemp("world")
    generate_dataset(path, num_scenes=1, duration_s=2.5, seed=1, progress=False, splits=(1, 0, 0))
    reader = NuScenesReader(path)
    return path, reader, reader.lidar_sweeps(reader.scenes[0]["token"])


def test_resolve_sync_keeps_ego_compensation_meaning():
    assert resolve_sync(None, True) == "gt"
    assert resolve_sync(None, False) == "none"
    assert resolve_sync("gt", False) == "none"  # the older flag wins over the default
    assert resolve_sync("icp", True) == "icp"
    with pytest.raises(ValueError, match="contradicts ego_compensation"):
        resolve_sync("icp", False)
    with pytest.raises(ValueError, match="sync must be one of"):
        resolve_sync("lidar", True)


def test_sync_none_is_ego_compensation_false_in_the_cache_config():
    cfg = dict(split="auto", splits={"train": []}, train_pairs=True, train_keyframe_stride=1)
    cfg.update(eval_keyframe_stride=2, history_train=30, history_eval=25)
    old = build_config("/r", "v", ClipSettings(GRID, ego_compensation=False), **cfg)
    new = build_config("/r", "v", ClipSettings(GRID, sync="none"), **cfg)
    default = build_config("/r", "v", ClipSettings(GRID), **cfg)
    assert old == new and old["ego_compensation"] is False
    # Defaults add no key: caches built before these settings keep their fingerprint.
    assert "sync" not in default and default["ego_compensation"] is True


def test_pose_error_by_hand():
    # 90 degrees about z and a (3, 4, 0) m shift against the identity: 5 m and 90 degrees.
    t, r = pose_error(_rigid(90.0, [3.0, 4.0, 0.0]), np.eye(4))
    assert t == pytest.approx(5.0) and r == pytest.approx(90.0)
    assert pose_error(_rigid(10, [1, 2, 3]), _rigid(10, [1, 2, 3])) == pytest.approx((0.0, 0.0))


def test_icp_recovers_a_known_rigid_transform(world):
    _, reader, sweeps = world
    target = reader.points_in_frame(sweeps[10], sweeps[10], False, None)
    truth = _rigid(3.0, [1.2, -0.4, 0.05])  # T_target_source
    source = transform_points(np.linalg.inv(truth), target)
    t, r = pose_error(register(source, target), truth)
    assert t < 0.05 and r < 0.5


def test_icp_between_synthetic_sweeps_matches_recorded_poses(world):
    # Two sweeps 0.2 s apart (moving agents included): within 5 cm / 0.5 degree of the poses.
    _, reader, sweeps = world
    src, tgt = sweeps[12], sweeps[16]
    est = register(
        reader.points_in_frame(src, src, False, None), reader.points_in_frame(tgt, tgt, False, None)
    )
    t, r = pose_error(est, relative_gt(reader, src, tgt))
    assert t < 0.05 and r < 0.5


def test_preprocess_with_icp_and_none(world, tmp_path):
    root = world[0]
    common = dict(grid=GRID, progress=False, history_train=17, train_pairs=False)
    gt = preprocess(root, tmp_path / "gt", **common)
    icp = preprocess(root, tmp_path / "icp", sync="icp", **common)
    none = preprocess(root, tmp_path / "none", sync="none", **common)
    assert icp["config"]["sync"] == "icp" and none["config"]["ego_compensation"] is False
    clips = gt["splits"]["train"]["clips"]
    assert clips and icp["splits"]["train"]["clips"] == clips

    def occ(out, cid):
        with np.load(tmp_path / out / "train" / "synth-0000" / f"{cid}.npz") as z:
            return set(z["occ"].tolist())

    a, b, c = occ("gt", clips[0]), occ("icp", clips[0]), occ("none", clips[0])
    # ICP nearly reproduces the recorded-pose occupancy; no synchronisation does not.
    assert len(a & b) / len(a | b) > 0.9
    assert len(a & c) / len(a | c) < len(a & b) / len(a | b)
