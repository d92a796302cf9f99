"""The scene split a cache is built from: the authors' (release), the earlier one (devkit), the
root's splits.json; resolved to names at preprocessing and recorded in the cache config."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from motionnet_pl.data import preprocess as pp
from motionnet_pl.data import splits
from motionnet_pl.data.grid import Grid
from motionnet_pl.data.nuscenes import NuScenesReader
from motionnet_pl.errors import ConfigError
from tests.fixtures.mini_nuscenes import write_mini_nuscenes

SHARED = Path(__file__).resolve().parents[3] / "shared" / "data" / "release_split.json"
GRID = Grid(x_range=(-8, 8), y_range=(-8, 8))
SHORT = dict(num_frames=2, frame_spacing=1, future_steps=2, history_train=2, history_eval=2)


def _trainval_root(tmp_path: Path, n: int = 850, real_at: int = 5) -> tuple[Path, list[str]]:
    """A v1.0-trainval root of ``n`` scenes whose scene.json order is NOT sorted by name: the
    names are a fixed permutation of scene-0000 ... The real scene (with its sweeps) sits at
    index ``real_at``; the others are copies without samples of their own."""
    info = write_mini_nuscenes(tmp_path / "root", version="v1.0-trainval")
    (scene,) = info.load_table("scene")
    names = [f"scene-{k:04d}" for k in np.random.default_rng(7).permutation(n)]
    records = []
    for i, name in enumerate(names):
        rec = dict(scene, name=name)
        if i != real_at:
            rec["token"] = f"copy-{i}"
        records.append(rec)
    info.save_table("scene", records)
    return info.root, names


def test_the_packaged_release_split_is_the_shared_one():
    ours = splits.release_split_indices()
    assert [len(ours[k]) for k in ("train", "val", "test")] == [500, 100, 250]
    assert sorted(sum(ours.values(), [])) == list(range(850))
    if SHARED.is_file():
        assert json.loads(SHARED.read_text()) == ours


def test_release_indices_resolve_in_scene_json_order(tmp_path):
    root, names = _trainval_root(tmp_path)
    assert names != sorted(names)
    got = splits.resolve_splits(root, None, "release")
    for split, indices in splits.release_split_indices().items():
        assert got[split] == [names[i] for i in indices]
    # Not what the index would name in a name-sorted table.
    first = splits.release_split_indices()["train"][0]
    assert got["train"][0] != f"scene-{first:04d}"


def test_preprocess_records_the_split_and_builds_the_indexed_scenes(tmp_path, monkeypatch):
    root, names = _trainval_root(tmp_path)
    monkeypatch.setattr(
        splits, "release_split_indices", lambda: {"train": [5], "val": [3], "test": [4]}
    )
    manifest = pp.preprocess(
        root, tmp_path / "cache", grid=GRID, split="release", progress=False, **SHORT
    )
    assert manifest["config"]["split"] == "release"
    assert manifest["splits"]["train"]["clips"]
    assert all(c.startswith(names[5] + "_") for c in manifest["splits"]["train"]["clips"])
    # The same cache asked with another split is refused naming the field.
    with pytest.raises(pp.CacheError, match="split"):
        pp.preprocess(root, tmp_path / "cache", grid=GRID, split="devkit", progress=False, **SHORT)


def test_bad_split_input_is_one_clear_line_before_any_work(tmp_path):
    mini = write_mini_nuscenes(tmp_path / "mini").root  # v1.0-mini
    out = tmp_path / "cache"
    with pytest.raises(ConfigError, match="data.split=release.*v1.0-trainval.*holds v1.0-mini"):
        pp.preprocess(mini, out, grid=GRID, split="release", progress=False, **SHORT)
    with pytest.raises(ConfigError, match="data.split=sorted: unknown split; expected one of"):
        pp.preprocess(mini, out, grid=GRID, split="sorted", progress=False, **SHORT)
    with pytest.raises(ConfigError, match="data.split=root: .*splits.json does not exist"):
        pp.preprocess(mini, out, grid=GRID, split="root", progress=False, **SHORT)
    assert not out.exists() or not any(out.rglob("*"))
    small, _ = _trainval_root(tmp_path / "small", n=20, real_at=0)
    with pytest.raises(ConfigError, match="indices go up to 849 but .*scene.json has 20 scenes"):
        splits.resolve_splits(small, None, "release", NuScenesReader(small))


def test_a_split_name_in_config_is_checked_by_the_schema():
    from motionnet_pl.config.compose import compose_config
    from motionnet_pl.config.schema import validate_config

    assert compose_config("train", "data=nuscenes").data.split == "release"
    assert compose_config("train").data.split == "auto"
    with pytest.raises(ConfigError, match="data.split"):
        validate_config(compose_config("train", "data.split=sorted"))
