"""Cache files: round trip, atomic write, validated read, fingerprint."""

from __future__ import annotations

import zipfile

import numpy as np
import pytest

from motionnet_pl.data import cache
from motionnet_pl.data.cache import CacheError

SHAPE = (2, 3, 4, 5)  # T, Z, H, W
F = 3


def make_clip() -> dict[str, np.ndarray]:
    """A hand-made clip: 3 occupied voxels, 2 non-empty cells on a 4 x 5 map, 3 future steps."""
    disp = np.zeros((2, F, 2), np.float32)
    disp[1, :, 0] = [0.1, 0.2, 0.3]
    valid = np.array([[True, True, True], [True, False, True]])
    return {
        "occ": np.array([0, 7, 119], np.uint32),  # 119 = 2*3*4*5 - 1, the last voxel
        "cells": np.array([3, 19], np.int32),
        "cat": np.array([[1, 0, 0, 0, 0], [0.2, 0.8, 0, 0, 0]], np.float32),
        "instance": np.array([0, 7], np.int32),
        "state": np.array([0, 1], np.uint8),
        "disp": disp,
        "valid": valid,
        "sensor_to_global": np.eye(4),
        "timestamp": np.array(1_532_402_927_647_951, np.int64),
        "shape": np.array(SHAPE, np.int64),
    }


def test_round_trip_keeps_values_and_dtypes(tmp_path):
    path = cache.clip_path(tmp_path, "train", "scene-0001_0030")
    assert path == tmp_path / "train" / "scene-0001" / "scene-0001_0030.npz"
    clip = make_clip()
    cache.write_clip(path, clip)
    back = cache.read_clip(path, shape=SHAPE, future_steps=F)
    assert set(back) == set(clip)
    for key, value in clip.items():
        assert back[key].dtype == value.dtype, key
        np.testing.assert_array_equal(back[key], value)
    assert back["valid"].dtype == np.bool_ and back["valid"][1].tolist() == [True, False, True]
    assert int(back["timestamp"]) == 1_532_402_927_647_951


def test_atomic_write_leaves_no_temp_file(tmp_path):
    path = tmp_path / "a" / "x_0001.npz"
    cache.write_clip(path, make_clip())
    cache.write_clip(path, make_clip())  # overwrite in place
    assert sorted(p.name for p in path.parent.iterdir()) == ["x_0001.npz"]


def test_failed_write_leaves_no_temp_file(tmp_path):
    clip = make_clip()
    clip["cat"] = clip["cat"].astype(np.float64)
    with pytest.raises(CacheError, match="'cat'.*float64.*float32"):
        cache.write_clip(tmp_path / "x_0001.npz", clip)
    assert list(tmp_path.iterdir()) == []


def test_truncated_file_names_the_file(tmp_path):
    path = tmp_path / "x_0001.npz"
    cache.write_clip(path, make_clip())
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(CacheError, match="x_0001.npz.*corrupt or truncated"):
        cache.read_clip(path)
    assert not cache.is_valid_clip(path)


def test_garbage_file_names_the_file(tmp_path):
    path = tmp_path / "x_0001.npz"
    path.write_bytes(b"not a zip at all")
    with pytest.raises(CacheError, match="x_0001.npz"):
        cache.read_clip(path)


def _rewrite(path, **changes):
    """Re-save a clip with some arrays replaced (as if edited by hand), bypassing write_clip."""
    clip = make_clip()
    clip.update(changes)
    np.savez_compressed(path, **clip)


def test_wrong_shape_names_the_field(tmp_path):
    path = tmp_path / "x_0001.npz"
    _rewrite(path, cat=np.zeros((2, 4), np.float32))
    with pytest.raises(CacheError, match=r"x_0001.npz: field 'cat' has shape \(2, 4\)"):
        cache.read_clip(path)


def test_wrong_future_steps_and_shape_against_manifest(tmp_path):
    path = tmp_path / "x_0001.npz"
    cache.write_clip(path, make_clip())
    with pytest.raises(CacheError, match="'disp'.*F=5"):
        cache.read_clip(path, future_steps=5)
    with pytest.raises(CacheError, match="'shape'.*expected \\(5, 3, 4, 5\\)"):
        cache.read_clip(path, shape=(5, 3, 4, 5))


def test_wrong_dtype_names_the_field(tmp_path):
    path = tmp_path / "x_0001.npz"
    _rewrite(path, valid=np.ones((2, F), np.uint8))
    with pytest.raises(CacheError, match="'valid' has dtype uint8, expected bool"):
        cache.read_clip(path)


def test_index_out_of_range_names_the_field(tmp_path):
    path = tmp_path / "x_0001.npz"
    _rewrite(path, occ=np.array([0, 120], np.uint32))  # 120 = T*Z*H*W: one past the end
    with pytest.raises(CacheError, match="'occ' has index 120, expected < T\\*Z\\*H\\*W = 120"):
        cache.read_clip(path)
    _rewrite(path, cells=np.array([3, 20], np.int32))  # H*W = 20
    with pytest.raises(CacheError, match="'cells'"):
        cache.read_clip(path)


def test_missing_field_and_pickled_object_refused(tmp_path):
    path = tmp_path / "x_0001.npz"
    clip = make_clip()
    del clip["state"]
    np.savez_compressed(path, **clip)
    with pytest.raises(CacheError, match="'state'"):
        cache.read_clip(path)
    np.savez_compressed(path, **make_clip(), extra=np.array([{"a": 1}], dtype=object))
    with pytest.raises(CacheError, match="x_0001.npz"):
        cache.read_clip(path)


def test_zip_with_bad_crc_is_corrupt(tmp_path):
    path = tmp_path / "x_0001.npz"
    clip = make_clip()
    np.savez(path, **clip)  # stored uncompressed so that a flipped byte is a CRC error
    data = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as z:
        info = z.getinfo("occ.npy")
    # The last byte of occ.npy's data is the high byte of 119 (0): make it 1.
    end = info.header_offset + 30 + len(info.filename) + len(info.extra) + info.compress_size
    data[end - 1] ^= 1
    path.write_bytes(bytes(data))
    with pytest.raises(CacheError, match="x_0001.npz.*corrupt"):
        cache.read_clip(path)


def test_remove_temp_files(tmp_path):
    (tmp_path / "s").mkdir()
    (tmp_path / "s" / ".tmp-x_0001.npz.abc").write_bytes(b"partial")
    (tmp_path / "s" / "x_0001.npz").write_bytes(b"kept")
    assert cache.remove_temp_files(tmp_path) == 1
    assert [p.name for p in (tmp_path / "s").iterdir()] == ["x_0001.npz"]


def test_fingerprint_is_canonical():
    a = {"num_frames": 5, "grid": {"x_range": [-32.0, 32.0], "voxel_size": [0.25, 0.25, 0.4]}}
    b = {"grid": {"voxel_size": [0.25, 0.25, 0.4], "x_range": [-32.0, 32.0]}, "num_frames": 5}
    assert cache.fingerprint(a) == cache.fingerprint(b)
    assert len(cache.fingerprint(a)) == 64
    assert cache.fingerprint(a) != cache.fingerprint({**a, "num_frames": 3})


def test_config_differences_names_nested_fields():
    have = {"num_frames": 5, "grid": {"voxel_size": [0.25, 0.25, 0.4]}}
    want = {"num_frames": 3, "grid": {"voxel_size": [0.5, 0.5, 0.4]}}
    assert cache.config_differences(have, want) == [
        "grid.voxel_size=[0.25, 0.25, 0.4], requested [0.5, 0.5, 0.4]",
        "num_frames=5, requested 3",
    ]


def test_json_round_trip_and_errors(tmp_path):
    cache.write_manifest(tmp_path, {"config": {}, "fingerprint": "f", "splits": {}})
    assert cache.read_manifest(tmp_path)["fingerprint"] == "f"
    assert [p.name for p in tmp_path.iterdir()] == ["manifest.json"]
    (tmp_path / "manifest.json").write_text("{broken")
    with pytest.raises(CacheError, match="manifest.json: not valid JSON"):
        cache.read_manifest(tmp_path)
    with pytest.raises(CacheError, match="missing"):
        cache.read_manifest(tmp_path / "nowhere")


# --- issue 20: names that stay inside the cache, temp files owned by their writer, modes --------


@pytest.mark.parametrize(
    ("split", "clip_id", "what"),
    [
        ("train", "../../etc/passwd_0001", "clip id"),
        ("train", "/abs/scene_0001", "clip id"),
        ("train", "..", "clip id"),
        ("train", "x\x00y_0001", "clip id"),
        ("train", "a\\b_0001", "clip id"),
        ("..", "scene_0001", "split name"),
        ("val/../..", "scene_0001", "split name"),
        ("train", "_0001", "scene name of clip id"),
    ],
)
def test_clip_paths_stay_inside_the_cache(tmp_path, split, clip_id, what):
    with pytest.raises(CacheError) as err:
        cache.clip_path(tmp_path, split, clip_id)
    name = split if what == "split name" else clip_id if what == "clip id" else ""
    assert str(err.value).startswith(f"{what} {name!r} is not a plain file name")


def test_a_manifest_naming_a_clip_outside_the_cache_is_refused(tmp_path):
    from motionnet_pl.data.dataset import ClipDataset

    outside = tmp_path / "outside_0001.npz"
    cache.write_clip(outside, make_clip())  # a valid clip file a reader that escaped would read
    root = tmp_path / "cache"
    config = {"grid": {"x_range": [-1, 1], "y_range": [-1.25, 1.25]}, "num_frames": 2}
    config.update(future_steps=F)
    manifest = {"config": config, "fingerprint": cache.fingerprint(config)}
    manifest["splits"] = {"train": {"clips": ["../../outside_0001"], "pairs": []}}
    cache.write_manifest(root, manifest)
    ds = ClipDataset(root, "train")
    with pytest.raises(CacheError, match="clip id '../../outside_0001' is not a plain file name"):
        ds[0]


def test_temp_files_carry_their_writer_and_live_writers_keep_them(tmp_path):
    import os
    import subprocess

    names = []
    cache._atomic_write(tmp_path / "a.json", lambda f: names.extend(os.listdir(tmp_path)))
    (name,) = names
    assert name.startswith(f"{cache.TEMP_PREFIX}a.json.{os.getpid()}.")

    live = subprocess.Popen(["sleep", "30"])
    dead = subprocess.Popen(["true"])
    dead.wait()
    try:
        for pid in (live.pid, dead.pid, os.getpid()):
            (tmp_path / f"{cache.TEMP_PREFIX}x_0001.npz.{pid}.abc123").write_bytes(b"partial")
        assert cache.remove_temp_files(tmp_path) == 1  # only the dead writer's
        left = sorted(p.name for p in tmp_path.glob(cache.TEMP_PREFIX + "*"))
        assert left == sorted(
            f"{cache.TEMP_PREFIX}x_0001.npz.{pid}.abc123" for pid in (live.pid, os.getpid())
        )
    finally:
        live.kill()
        live.wait()


@pytest.mark.parametrize(
    ("umask", "file_mode", "dir_mode"), [(0o022, 0o644, 0o755), (0o002, 0o664, 0o775)]
)
def test_cache_files_and_folders_follow_the_umask(tmp_path, umask, file_mode, dir_mode):
    import os
    import stat

    old = os.umask(umask)
    try:
        assert cache.current_umask() == umask
        path = cache.clip_path(tmp_path / "c", "train", "s_0001")
        cache.write_clip(path, make_clip())
        cache.write_json(tmp_path / "c" / cache.MANIFEST_NAME, {"a": 1})
    finally:
        os.umask(old)
    assert stat.S_IMODE(path.stat().st_mode) == file_mode
    assert stat.S_IMODE((tmp_path / "c" / cache.MANIFEST_NAME).stat().st_mode) == file_mode
    for folder in (tmp_path / "c", path.parent.parent, path.parent):
        assert stat.S_IMODE(folder.stat().st_mode) == dir_mode


def test_write_json_leaves_an_identical_file_untouched(tmp_path):
    path = tmp_path / "m.json"
    cache.write_json(path, {"a": [1, 2]})
    before = path.stat().st_ino  # an atomic rewrite replaces the file: another inode
    cache.write_json(path, {"a": [1, 2]})
    assert path.stat().st_ino == before
    cache.write_json(path, {"a": [1, 3]})
    assert cache.read_json(path) == {"a": [1, 3]}
