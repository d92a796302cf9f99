"""BEV pictures (the paper's Figures 1, 4 and 5) and scene animations (`motionnet-vis`).

Every picture is drawn in the ego car's view: x (grid axis H, forward) points up and y (grid
axis W, left) points left, so the image shows the cell ``(h, w)`` at row ``H - 1 - h`` and column
``W - 1 - w``. Plot coordinates are ``(u, v) = (-y, x)`` in metres.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only: no display on the machines that train
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402

from motionnet_pl.data.classes import CLASS_NAMES  # noqa: E402
from motionnet_pl.data.grid import Grid  # noqa: E402

# The paper's Figure 5: grey background, blue vehicle, red pedestrian, orange bicycle, green
# others. RGB, 0..255; empty cells are white. One place for these colours.
CLASS_COLOURS: np.ndarray = np.array(
    [
        (160, 160, 160),  # background
        (0, 0, 255),  # vehicle
        (255, 0, 0),  # pedestrian
        (255, 165, 0),  # bicycle
        (0, 160, 0),  # others
    ],
    dtype=np.uint8,
)


EMPTY_COLOUR = np.array((255, 255, 255), dtype=np.uint8)


EMPTY = -1  # class index of an empty cell in a class map


EGO_LENGTH_M, EGO_WIDTH_M = 4.0, 1.8  # the ego-car marker, metres (x, y)


def class_map(scores: np.ndarray, non_empty: np.ndarray) -> np.ndarray:
    """int [H, W]: top class of ``scores [5, H, W]`` (soft targets or logits), -1 where empty."""
    scores = np.asarray(scores)
    non_empty = np.asarray(non_empty, dtype=bool)
    if scores.ndim != 3 or scores.shape[0] != len(CLASS_NAMES):
        raise ValueError(f"class scores must be [5, H, W], got shape {scores.shape}")
    if non_empty.shape != scores.shape[1:]:
        raise ValueError(f"non_empty must be {scores.shape[1:]}, got {non_empty.shape}")
    return np.where(non_empty, scores.argmax(axis=0), EMPTY)


def colour_image(classes: np.ndarray) -> np.ndarray:
    """uint8 [H, W, 3] colours of a class map ``[H, W]`` (-1 = empty -> white), grid layout."""
    classes = np.asarray(classes)
    img = np.broadcast_to(EMPTY_COLOUR, (*classes.shape, 3)).copy()
    filled = classes >= 0
    img[filled] = CLASS_COLOURS[classes[filled]]
    return img


def _extent(grid: Grid) -> tuple[float, float, float, float]:
    """imshow extent (left, right, bottom, top) of the ego view in (u, v) = (-y, x) metres."""
    xc, yc = grid.cell_centres()
    sx, sy, _ = grid.voxel_size
    return (-(yc[-1] + sy / 2), -(yc[0] - sy / 2), xc[0] - sx / 2, xc[-1] + sx / 2)


def cell_to_plot(grid: Grid, h: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Plot coordinates (u, v) = (-y, x), metres, of the centres of cells ``(h, w)``."""
    xc, yc = grid.cell_centres()
    return -yc[np.asarray(w)], xc[np.asarray(h)]


def draw_bev(
    ax: Any,
    classes: np.ndarray,
    grid: Grid,
    disp: np.ndarray | None = None,
    title: str | None = None,
    arrow_stride: int = 4,
    min_arrow_m: float = 0.2,
) -> None:
    """Draw one BEV map on ``ax``: cell colours by class, motion arrows, the ego car.

    ``classes``: int [H, W] (``class_map``); ``disp``: float [2, H, W] displacement (x, y) in
    metres, drawn as arrows from every ``arrow_stride``-th non-empty cell whose norm exceeds
    ``min_arrow_m``.
    """
    img = colour_image(classes)[::-1, ::-1]  # x up, y left (module docstring)
    ax.imshow(img, extent=_extent(grid), interpolation="nearest", origin="upper")
    if disp is not None:
        disp = np.asarray(disp)
        hh, ww = np.meshgrid(
            np.arange(0, classes.shape[0], arrow_stride),
            np.arange(0, classes.shape[1], arrow_stride),
            indexing="ij",
        )
        dx, dy = disp[0][hh, ww], disp[1][hh, ww]
        keep = (classes[hh, ww] >= 0) & (np.hypot(dx, dy) > min_arrow_m)
        u, v = cell_to_plot(grid, hh[keep], ww[keep])
        ax.quiver(
            u, v, -dy[keep], dx[keep], angles="xy", scale_units="xy", scale=1.0,
            color="black", width=0.004,
        )  # fmt: skip
    ax.add_patch(
        Rectangle(
            (-EGO_WIDTH_M / 2, -EGO_LENGTH_M / 2), EGO_WIDTH_M, EGO_LENGTH_M,
            facecolor="black", edgecolor="yellow", linewidth=0.8, zorder=3,
        )
    )  # fmt: skip
    ext = _extent(grid)
    ax.set_xlim(ext[0], ext[1])
    ax.set_ylim(ext[2], ext[3])
    ax.set_xticks([])
    ax.set_yticks([])
    if title:
        ax.set_title(title, fontsize=9)


def bev_pair_figure(
    gt: Mapping[str, np.ndarray],
    pred: Mapping[str, np.ndarray] | None,
    grid: Grid,
    figsize: tuple[float, float] = (8.0, 4.0),
    dpi: int = 100,
    arrow_stride: int = 4,
    title: str | None = None,
) -> Figure:
    """Ground truth (left) and prediction (right) as in the paper's Figure 5.

    ``gt``: ``cat [5, H, W]``, ``non_empty [H, W]``, ``disp [2, H, W]`` (1 s, metres, invalid
    cells zeroed). ``pred``: ``cls [5, H, W]`` logits and ``disp [2, H, W]`` (1 s, absolute,
    jitter-suppressed); drawn on the ground truth's non-empty cells. None: ground truth only.
    """
    panels = 1 if pred is None else 2
    fig = Figure(figsize=figsize if panels == 2 else (figsize[0] / 2, figsize[1]), dpi=dpi)
    axes = [fig.add_axes([i / panels, 0.0, 1.0 / panels, 0.92]) for i in range(panels)]
    gt_classes = class_map(gt["cat"], gt["non_empty"])
    draw_bev(axes[0], gt_classes, grid, gt.get("disp"), "ground truth", arrow_stride)
    if pred is not None:
        pred_classes = class_map(pred["cls"], gt["non_empty"])
        draw_bev(axes[1], pred_classes, grid, pred.get("disp"), "prediction", arrow_stride)
    if title:
        fig.suptitle(title, fontsize=9, y=0.995)
    return fig


def batch_panels(
    batch: Mapping[str, Any], index: int = 0, pred_cls: Any = None, pred_disp: Any = None
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray] | None]:
    """The ``gt`` and ``pred`` mappings of ``bev_pair_figure`` for item ``index`` of a batch.

    ``pred_cls``: ``[B, 5, H, W]`` logits; ``pred_disp``: ``[B, 20, 2, H, W]`` absolute (the
    last step, 1 s, is drawn). Tensors or arrays.
    """

    def np_(x: Any) -> np.ndarray:
        return x.detach().cpu().numpy() if hasattr(x, "detach") else np.asarray(x)

    valid = np_(batch["valid"][index])[-1]
    gt = {
        "cat": np_(batch["cat"][index]),
        "non_empty": np_(batch["non_empty"][index]).astype(bool),
        "disp": np_(batch["disp"][index])[-1] * valid[None],
    }
    if pred_cls is None:
        return gt, None
    pred = {"cls": np_(pred_cls[index])}
    if pred_disp is not None:
        pred["disp"] = np_(pred_disp[index])[-1]
    return gt, pred


def input_frames_figure(bev: Any, grid: Grid, dpi: int = 100) -> Figure:
    """The BEV input frames ``bev [T, Z, H, W]`` (oldest first): occupied cells per frame."""
    bev = bev.detach().cpu().numpy() if hasattr(bev, "detach") else np.asarray(bev)
    if bev.ndim != 4:
        raise ValueError(f"bev must be [T, Z, H, W], got shape {bev.shape}")
    t = bev.shape[0]
    fig = Figure(figsize=(2.2 * t, 2.4), dpi=dpi)
    for i in range(t):
        ax = fig.add_axes([i / t, 0.0, 1.0 / t, 0.88])
        occupied = bev[i].any(axis=0)
        classes = np.where(occupied, 0, EMPTY)
        draw_bev(ax, classes, grid, title=f"t = {(i - t + 1) * 0.2:+.1f} s")
    return fig


def figure_to_array(fig: Figure) -> np.ndarray:
    """uint8 [rows, cols, 3] pixels of a rendered figure (row 0 at the top)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def save_figure(fig: Figure, path: str | Path) -> Path:
    """Write a figure as PNG (folders created); returns the path."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    FigureCanvasAgg(fig)
    fig.savefig(path)
    return path
