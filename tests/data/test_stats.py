"""Realism statistics (``motionnet-data stats``): known answers on hand-built points and tables."""

from __future__ import annotations

import numpy as np
import pytest

from motionnet_pl.data import cli
from motionnet_pl.data.nuscenes import NuScenesReader
from motionnet_pl.data.stats import (
    annotation_stats,
    dataset_stats,
    format_stats,
    point_stats,
    static_model_row,
    static_model_stats,
)
from motionnet_pl.data.synth import generate_dataset


def test_point_stats_count_voxels_layers_cells_and_ranges_by_hand():
    points = np.array(
        [
            [0.1, 0.1, -1.9],  # cell (128, 128), z layer floor(-4.75) + 8 = 3
            [0.2, 0.2, -1.85],  # same voxel
            [12.0, 0.0, 1.0],  # cell (176, 128), z layer floor(2.5) + 8 = 10
            [12.0, 0.0, -1.9],  # same column, layer 3
            [40.0, 0.0, 0.0],  # outside the crop
        ]
    )
    s = point_stats(points)
    assert s["points"] == 5
    assert s["occupied_voxels"] == 3
    assert s["occupied_bev_cells"] == 2
    layers = np.zeros(13, dtype=int)
    layers[3], layers[10] = 2, 1
    assert s["occupied_voxels_per_z"] == layers.tolist()
    assert s["z_min"] == pytest.approx(-1.9)
    # Planar ranges 0.14, 0.28, 12, 12, 40 m.
    assert s["range_fraction"] == pytest.approx([0.4, 0.4, 0.0, 0.2, 0.0])


def test_annotation_stats_of_the_hand_built_dataset(mini_nuscenes):
    s = annotation_stats(NuScenesReader(mini_nuscenes.root, mini_nuscenes.version))
    assert (s["annotations"], s["instances"], s["keyframes"]) == (7, 3, 3)
    assert s["annotations_per_class"] == {"vehicle": 3, "pedestrian": 2, "bicycle": 0, "others": 2}
    assert s["instances_per_class"] == {"vehicle": 1, "pedestrian": 1, "bicycle": 0, "others": 1}
    # Car: (5, 2) m per 0.5 s twice; pedestrian: 1 m in 0.5 s; barrier: standing still.
    car = np.hypot(5.0, 2.0) / 0.5
    assert s["speed_percentiles"]["vehicle"] == pytest.approx([car, car, car])
    assert s["speed_percentiles"]["pedestrian"] == pytest.approx([2.0, 2.0, 2.0])
    assert s["speed_percentiles"]["others"] == pytest.approx([0.0, 0.0, 0.0])
    assert s["stopped_share"] == {"vehicle": 0.0, "pedestrian": 0.0, "others": 1.0}
    # 4 steps (car 2, pedestrian 1, barrier 1), the barrier's is zero; the car's size changes.
    assert s["zero_step_share"] == pytest.approx(0.25)
    assert s["constant_size_share"] == pytest.approx(2 / 3)


@pytest.fixture(scope="module")
def tiny_world(tmp_path_factory):
    """One 3.5 s scene, the test split."""
    root = tmp_path_factory.mktemp("stats_world")
    generate_dataset(root, 1, seed=1, duration_s=3.5, progress=False, splits=(0.0, 0.0, 1.0))
    return root


def _recomputed(data, border: int):
    """(slow-cell errors, moving cells, evaluated cells, one-hot cells per class) of a clip
    dataset: the 1 s displacement norm of moving, valid, non-empty cells ``border`` or more
    cells from the edge with norm < 5 m (slow)."""
    slow, moving, cells = [], 0, 0
    per_class = np.zeros(5, dtype=int)
    for i in range(len(data)):
        item = data[i]
        norm = np.linalg.norm(item["disp"].numpy(), axis=1)  # [F, H, W]
        centre = np.zeros(norm.shape[1:], dtype=bool)
        centre[border:-border, border:-border] = True
        region = item["non_empty"].numpy() & centre
        evaluated = region & item["valid"].numpy()[-1]
        not_static = ~(norm <= 0.01).all(axis=0)
        slow.append(norm[-1][evaluated & not_static & (norm[-1] < 5.0)])
        moving += int((item["state"].numpy().astype(bool) & region).sum())
        cells += int(region.sum())
        cat = item["cat"].numpy()
        one_hot = region & (cat.max(axis=0) >= 1 - 1e-6)
        per_class += np.bincount(cat.argmax(axis=0)[one_hot], minlength=5)
    return np.concatenate(slow), moving, cells, per_class


def test_static_model_errors_are_the_true_displacements_of_the_test_clips(tiny_world, tmp_path):
    from motionnet_pl.data.dataset import ClipDataset

    sm = static_model_stats(tiny_world, cache_dir=tmp_path / "cache")
    data = ClipDataset(tmp_path / "cache", "test")
    assert sm["clips"] == len(data) > 0 and sm["test_scenes"] == 1
    # Recomputed from the clips on the 240 x 240 centre (border 8), and any other border.
    for border, got in ((8, sm), (40, static_model_row(tmp_path / "cache", border=40))):
        slow, moving, cells, per_class = _recomputed(data, border)
        assert len(slow) == got["group_cells"]["slow"] > 0
        assert got["err_slow_mean"] == pytest.approx(slow.mean(), rel=1e-5)
        assert got["err_slow_median"] == pytest.approx(np.median(slow), rel=1e-5)
        assert got["err_static_mean"] == 0.0
        assert got["moving_cell_share"] == pytest.approx(moving / cells)
        assert list(got["cells_per_class"].values()) == per_class.tolist()


def test_stats_table_of_a_world_names_every_figure(tiny_world):
    stats = dataset_stats(tiny_world, static_model=False, max_sweeps=3)
    assert stats["sweeps"]["sweeps"] == 3 and stats["static_model"] is None
    text = format_stats(stats, {"sweeps": 1, **point_stats(np.zeros((4, 3)))})
    for phrase in ("points per sweep", "z layer 0 [-3.2, -2.8)", "occupied BEV cells",
                   "| vehicle |", "steps with exactly zero motion"):  # fmt: skip
        assert phrase in text
    # Labelled boxes jitter: no step of a parked car or a cone is exactly zero.
    assert stats["annotations"]["zero_step_share"] == 0.0


def test_cli_stats_on_a_root_without_tables_names_the_first_missing_one(tmp_path, capsys):
    (tmp_path / "v1.0-mini").mkdir()
    (tmp_path / "v1.0-mini" / "attribute.json").write_text("[]")
    assert cli.main(["stats", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "'calibrated_sensor' is missing" in err and "calibrated_sensor.json" in err


def test_cli_stats_on_a_folder_that_is_no_dataset(tmp_path, capsys):
    assert cli.main(["stats", str(tmp_path / "nothing")]) == 2
    assert "does not exist" in capsys.readouterr().err
