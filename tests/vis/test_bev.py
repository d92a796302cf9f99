"""BEV figures: class colours at known cells, the ego-view orientation, files written."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from motionnet_pl.data.grid import Grid
from motionnet_pl.vis.bev import (
    CLASS_COLOURS,
    bev_pair_figure,
    cell_to_plot,
    class_map,
    colour_image,
    figure_to_array,
    input_frames_figure,
    save_figure,
)
from motionnet_pl.vis.cli import animate_scene

# 16 x 16 cells of 0.5 m: x and y in [-4, 4].
GRID = Grid(x_range=(-4.0, 4.0), y_range=(-4.0, 4.0), voxel_size=(0.5, 0.5, 0.4))
GREY, BLUE, RED, ORANGE, GREEN = (tuple(int(c) for c in rgb) for rgb in CLASS_COLOURS)
WHITE = (255, 255, 255)


def one_hot(classes: np.ndarray) -> np.ndarray:
    """[5, H, W] one-hot of a class map (-1 = empty -> all zero)."""
    return (classes[None] == np.arange(5)[:, None, None]).astype(np.float32)


def pixel_of(fig, ax, grid: Grid, h: int, w: int, img: np.ndarray) -> tuple[int, int, int]:
    """RGB of the rendered pixel at the centre of cell (h, w) of ``ax``."""
    u, v = cell_to_plot(grid, np.array([h]), np.array([w]))
    px, py = ax.transData.transform((u[0], v[0]))
    row, col = int(round(img.shape[0] - py)), int(round(px))
    return tuple(int(c) for c in img[row, col])


def test_class_map_takes_the_top_class_and_marks_empty_cells():
    scores = np.zeros((5, 2, 2), dtype=np.float32)
    scores[2, 0, 0] = 0.6  # pedestrian
    scores[0, 0, 0] = 0.4
    scores[1, 0, 1] = 1.0  # vehicle
    scores[4, 1, 0] = 3.0  # others (logits work too)
    non_empty = np.array([[True, True], [True, False]])
    np.testing.assert_array_equal(class_map(scores, non_empty), [[2, 1], [4, -1]])
    np.testing.assert_array_equal(colour_image(np.array([[-1, 3]]))[0], [WHITE, ORANGE])


def test_class_map_rejects_a_wrong_shape_with_the_shape():
    with pytest.raises(ValueError, match=r"\[5, H, W\].*\(4, 2, 2\)"):
        class_map(np.zeros((4, 2, 2)), np.ones((2, 2), bool))


def test_pixel_colours_at_cells_of_known_class_in_the_ego_view():
    """Ground truth classes at known cells; the prediction panel shows its own classes.

    Cell (14, 2) is x = 3.25 m (front), y = -2.75 m (right): it must be drawn in the upper
    right of the panel, so the pixel colour there proves the x-up / y-left orientation.
    """
    gt_classes = np.full((16, 16), -1)
    gt_classes[14, 2] = 1  # vehicle, front right
    gt_classes[1, 13] = 2  # pedestrian, rear left
    gt_classes[13, 13] = 3  # bicycle, front left
    gt_classes[2, 2] = 4  # others, rear right
    gt_classes[8, 0] = 0  # background, right edge
    non_empty = gt_classes >= 0
    pred_classes = np.where(non_empty, 1, -1)  # the prediction calls everything a vehicle
    fig = bev_pair_figure(
        {"cat": one_hot(gt_classes), "non_empty": non_empty},
        {"cls": one_hot(pred_classes)},
        GRID,
        figsize=(8.0, 4.0),
        dpi=100,
    )
    img = figure_to_array(fig)
    assert img.shape == (400, 800, 3)
    gt_ax, pred_ax = fig.axes[:2]
    expected = {(14, 2): BLUE, (1, 13): RED, (13, 13): ORANGE, (2, 2): GREEN, (8, 0): GREY}
    for (h, w), colour in expected.items():
        assert pixel_of(fig, gt_ax, GRID, h, w, img) == colour, (h, w)
        assert pixel_of(fig, pred_ax, GRID, h, w, img) == BLUE, (h, w)
    assert pixel_of(fig, gt_ax, GRID, 12, 4, img) == WHITE  # an empty cell
    # The orientation by hand: the front-right vehicle cell is in the upper right quadrant.
    u, v = cell_to_plot(GRID, np.array([14]), np.array([2]))
    assert u[0] == pytest.approx(2.75) and v[0] == pytest.approx(3.25)
    # The ego car is drawn at the origin, in black.
    px, py = gt_ax.transData.transform((0.0, 0.0))
    assert tuple(img[int(round(400 - py)), int(round(px))]) == (0, 0, 0)


def test_motion_arrows_are_drawn_only_for_moving_non_empty_cells(tmp_path):
    classes = np.full((16, 16), -1)
    classes[12, 4] = 1
    classes[4, 12] = 0
    disp = np.zeros((2, 16, 16), dtype=np.float32)
    disp[0, 12, 4] = 2.0  # 2 m forward: drawn
    disp[0, 4, 12] = 0.1  # below the 0.2 m threshold: not drawn
    disp[0, 0, 0] = 5.0  # an empty cell: not drawn
    fig = bev_pair_figure(
        {"cat": one_hot(classes), "non_empty": classes >= 0, "disp": disp}, None, GRID
    )
    (quiver,) = [c for c in fig.axes[0].collections if hasattr(c, "U")]
    np.testing.assert_allclose(quiver.U, [0.0])  # u = -dy
    np.testing.assert_allclose(quiver.V, [2.0])  # v = dx
    path = save_figure(fig, tmp_path / "fig" / "one.png")
    assert path.stat().st_size > 1000


def test_input_frames_figure_has_one_panel_per_frame():
    bev = np.zeros((5, 3, 16, 16), dtype=np.float32)
    bev[:, 1, 3, 3] = 1
    fig = input_frames_figure(bev, GRID)
    assert len(fig.axes) == 5
    with pytest.raises(ValueError, match="T, Z, H, W"):
        input_frames_figure(bev[0], GRID)


def test_animate_scene_writes_a_gif_and_refuses_other_suffixes(tmp_path):
    from motionnet_pl.data.cache_index import load_cache
    from motionnet_pl.data.preprocess import preprocess
    from motionnet_pl.data.synth import generate_dataset

    root = tmp_path / "world"
    generate_dataset(
        root, num_scenes=1, duration_s=3.5, seed=0, progress=False, splits=(0.0, 0.0, 1.0)
    )
    cache = tmp_path / "cache"
    preprocess(root, cache, grid=Grid(x_range=(-4.0, 4.0), y_range=(-4.0, 4.0)), progress=False)
    assert load_cache(cache)["splits"]["test"]["clips"]
    out = animate_scene(cache, tmp_path / "scene.gif", split="test", limit=2, dpi=40)
    assert out.read_bytes()[:6] in (b"GIF87a", b"GIF89a")
    with pytest.raises(ValueError, match=r"\.gif or \.mp4"):
        animate_scene(cache, tmp_path / "scene.avi", split="test")
    with pytest.raises(ValueError, match="no clips of scene 'nope'"):
        animate_scene(cache, tmp_path / "scene.gif", split="test", scene="nope")
    if shutil.which("ffmpeg") is None:
        with pytest.raises(RuntimeError, match="ffmpeg"):
            animate_scene(cache, tmp_path / "scene.mp4", split="test")
