"""ClipSettings: the one home of what a clip is, built from a config or changed field by field."""

from __future__ import annotations

import pytest

from motionnet_pl.data.clips import DEFAULT_CLIP, ClipSettings
from motionnet_pl.data.grid import Grid


def test_defaults_are_the_papers_clip():
    st = ClipSettings()
    assert (st.num_frames, st.frame_spacing, st.future_steps) == (5, 4, 20)
    assert st.sync == "gt" and st.ego_compensation and st.representation == "bev"
    assert st.shape == (5, 13, 256, 256) and st == DEFAULT_CLIP


def test_from_config_reads_a_data_config_and_ignores_other_keys():
    cfg = {
        "grid": {
            "_target_": "motionnet_pl.data.grid.Grid",
            "x_range": [-4.0, 4.0],
            "y_range": [-4.0, 4.0],
            "z_range": [-3.0, 2.0],
            "voxel_size": [0.25, 0.25, 0.4],
        },
        "num_frames": 3,
        "frame_spacing": 2,
        "input_voxel_scale": [1, 1, 1],
        "synthetic": {"num_scenes": 4},  # not a clip setting: ignored
        "split": "auto",
    }
    st = ClipSettings.from_config(cfg)
    assert st.grid == Grid(x_range=(-4, 4), y_range=(-4, 4))
    assert (st.num_frames, st.frame_spacing, st.future_steps) == (3, 2, 20)
    assert st.input_voxel_scale == (1.0, 1.0, 1.0)
    assert st.shape == (3, 13, 32, 32)
    assert ClipSettings.from_config(None) == ClipSettings()
    assert ClipSettings.from_config(cfg, num_frames=2).num_frames == 2


def test_replace_changes_fields_and_refuses_unknown_names():
    st = ClipSettings(sync="none")
    assert not st.ego_compensation
    # A new sync mode is taken as given, not undone by the resolved ego_compensation=False.
    assert st.replace(sync="gt").sync == "gt"
    assert ClipSettings().replace(ego_compensation=False).sync == "none"
    assert (
        ClipSettings().replace() is not None
        and ClipSettings().replace(future_steps=5).future_steps == 5
    )
    with pytest.raises(ValueError, match=r"unknown field\(s\) \['frames'\]"):
        ClipSettings().replace(frames=3)
    with pytest.raises(ValueError, match="num_frames must be >= 1, got 0"):
        ClipSettings().replace(num_frames=0)


def test_cache_fields_are_the_clip_part_of_the_cache_config():
    assert ClipSettings().cache_fields() == {
        "grid": Grid().to_dict(),
        "num_frames": 5,
        "frame_spacing": 4,
        "future_steps": 20,
        "ego_compensation": True,
    }
    assert ClipSettings(max_points=100, representation="pillar").cache_fields()["points"] == {
        "max_points": 100
    }
