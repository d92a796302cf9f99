"""Streaming prediction: one sweep in, the BEV prediction of the newest frame out, with the
past frames kept voxelised."""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

from motionnet_pl.data.grid import Grid
from motionnet_pl.deploy.fast import FastPredictor, compile_for_inference
from motionnet_pl.models.output import MotionNetOutput
from motionnet_pl.models.postprocess import suppress_jitter


# ------------------------------------------------------------------------------------ streaming
def voxel_cells(
    frames: Sequence[np.ndarray],
    grid: Grid,
    remove_close: float | None = None,
    transforms: Sequence[np.ndarray | None] | None = None,
) -> list[np.ndarray]:
    """Per frame, the flat indices into ``[T, H, W, Z]`` of its occupied voxels (with
    repeats); see ``voxelise_frames``. Frame by frame: one frame's columns stay in cache."""
    if not frames:
        raise ValueError("voxelise_frames: need at least one frame")
    transforms = list(transforms) if transforms is not None else [None] * len(frames)
    if len(transforms) != len(frames):
        raise ValueError(f"voxelise_frames: {len(transforms)} transforms for {len(frames)} frames")
    shape = grid.shape_xyz
    cells = []
    for t, (pts, m) in enumerate(zip(frames, transforms, strict=True)):
        if pts.ndim != 2 or pts.shape[1] < 3:
            raise ValueError(f"voxelise_frames: frame {t} must be [N, >=3], got {pts.shape}")
        cols = [pts[:, a] for a in range(3)]
        if m is not None:  # as transform_points: float64, rounded to the points' float32
            src = [c.astype(np.float64) for c in cols]
            out = np.float32 if pts.dtype == np.float32 else np.float64
            cols = [
                (m[a, 0] * src[0] + m[a, 1] * src[1] + m[a, 2] * src[2] + m[a, 3]).astype(out)
                for a in range(3)
            ]
        keep = np.ones(len(pts), dtype=bool)
        if remove_close:
            keep &= ~((np.abs(cols[0]) < remove_close) & (np.abs(cols[1]) < remove_close))
        flat = np.full(len(pts), t, dtype=np.int64)
        for axis in range(3):
            i, inside = grid.axis_index(axis, cols[axis])
            keep &= inside
            flat = flat * shape[axis] + i
        cells.append(flat[keep])
    return cells


def voxelise_frames(
    frames: Sequence[np.ndarray],
    grid: Grid,
    remove_close: float | None = None,
    transforms: Sequence[np.ndarray | None] | None = None,
) -> np.ndarray:
    """uint8 ``[T, H, W, Z]``: 1 in the voxels holding a point of frame ``t`` (points
    ``[N_t, >=3]`` in the grid's frame), i.e. ``data.bev.occupancy`` of every frame with the
    height axis last (the channels-last memory of the model input).

    ``transforms``: per frame a 4x4 matrix (or None) moving its points into the grid's frame
    first, as ``geometry.transform_points`` (float64, the result rounded to float32).
    ``remove_close``: then drop the points with |x| < r and |y| < r (the ego square, SPEC
    section 1), as the preprocessing does before voxelising. The cell index is
    ``Grid.axis_index``, as in ``Grid.cell_index`` (float64, strict crop). All of it runs one
    coordinate column at a time, several times faster than on [N, 3] blocks.
    """
    return fill_voxels(voxel_cells(frames, grid, remove_close, transforms), grid)


def fill_voxels(cells: Sequence[np.ndarray], grid: Grid) -> np.ndarray:
    """uint8 ``[T, H, W, Z]`` (T = ``len(cells)``) with 1 at the flat indices of ``cells``."""
    occ = np.zeros((len(cells), *grid.shape_xyz), dtype=np.uint8)
    occ.reshape(-1)[np.concatenate(cells)] = 1
    return occ


STAGES = ("compensate", "occupancy", "model", "postprocess")


@dataclass
class StreamingPrediction:
    """The BEV prediction for the newest sweep (numpy, the grid of the predictor).

    disp:      float32 [S, 2, H, W] absolute displacement to each future step, metres,
               jitter-suppressed (S = 20 steps of 0.05 s; channel 0 is x = axis H).
    cls:       int64 [H, W] predicted class (0 background .. 4 others).
    state:     int64 [H, W] predicted motion state (0 static, 1 moving).
    occupied:  bool [H, W] cells of the newest sweep holding at least one point.
    timestamp: timestamp of the newest sweep as given to ``push`` (nuScenes: microseconds).
    history_complete: False while fewer than ``(T - 1) * spacing + 1`` sweeps have been pushed;
               the missing past frames are then the oldest sweep pushed so far.
    timings:   seconds per stage (``STAGES``) and ``total``.
    """

    disp: np.ndarray
    cls: np.ndarray
    state: np.ndarray
    occupied: np.ndarray
    timestamp: int | None
    history_complete: bool
    timings: dict[str, float] = field(default_factory=dict)


class StreamingPredictor:
    """Online MotionNet: one LiDAR sweep in, the prediction for that sweep out.

    Keeps the last ``(num_frames - 1) * frame_spacing + 1`` sweeps (points in their own sensor
    frame and the sensor -> global pose) in a ring buffer. Each ``push`` moves the past sweeps
    that the input uses (every ``frame_spacing``-th one back from the newest, SPEC section 1)
    into the newest sweep's sensor frame, drops the points with |x| < ``remove_close`` and
    |y| < ``remove_close``, voxelises every frame (``voxelise_frames``, equal to
    ``data.bev.occupancy``), runs the model and suppresses jitter
    (``postprocess.suppress_jitter``).

    Timings (``StreamingPrediction.timings``, seconds): ``compensate`` (the rigid transforms of
    the past sweeps), ``occupancy`` (moving their points, dropping the ego square and
    voxelising, one pass per coordinate column), ``model`` (with a
    ``FastPredictor``, the network, jitter suppression and argmax in one compiled graph; with
    any other callable, the call alone) and ``postprocess`` (the rest: jitter suppression for
    other callables, results to numpy).

    Args:
        model: a network ``bev [1, T, Z, H, W] -> MotionNetOutput`` (prepared here with
            ``compile_for_inference(model, **fast)``), or an already prepared callable
            (``FastPredictor``), used as it is.
        grid: the BEV grid the model was trained on.
        num_frames: input frames T; ``frame_spacing``: sweeps between them (4 = 0.2 s at 20 Hz).
        remove_close: half-side of the ego square to drop, metres (None: keep all).
        postprocess: ``suppress_jitter`` keyword arguments (``use_class``, ``use_state``,
            ``min_norm``).
        fast: ``compile_for_inference`` keyword arguments when ``model`` is an ``nn.Module``.
    """

    def __init__(
        self,
        model: nn.Module | Callable[[torch.Tensor], MotionNetOutput],
        grid: Grid | None = None,
        num_frames: int = 5,
        frame_spacing: int = 4,
        remove_close: float | None = 1.0,
        postprocess: dict | None = None,
        fast: dict | None = None,
    ):
        if num_frames < 1 or frame_spacing < 1:
            raise ValueError(
                f"num_frames and frame_spacing must be >= 1, got {num_frames}, {frame_spacing}"
            )
        self.grid = grid or Grid()
        self.num_frames = int(num_frames)
        self.frame_spacing = int(frame_spacing)
        self.remove_close = remove_close
        self.postprocess = dict(postprocess or {})
        if isinstance(model, nn.Module):
            self.predict = compile_for_inference(model, **dict(fast or {}))
        else:
            self.predict = model
        # A FastPredictor runs the network, jitter suppression and argmax as one graph.
        self._fused = (
            self.predict.postprocessed(**self.postprocess)
            if isinstance(self.predict, FastPredictor)
            else None
        )
        self.history = (self.num_frames - 1) * self.frame_spacing + 1
        self._buffer: deque[tuple[np.ndarray, np.ndarray]] = deque(maxlen=self.history)

    def reset(self) -> None:
        """Forget every buffered sweep (a new scene)."""
        self._buffer.clear()

    def __len__(self) -> int:
        return len(self._buffer)

    def push(
        self, points: np.ndarray, sensor_to_global: np.ndarray, timestamp: int | None = None
    ) -> StreamingPrediction:
        """Add the newest sweep and predict for it.

        Args:
            points: float [N, >=3] (x, y, z, ... metres) in the sweep's own sensor frame.
            sensor_to_global: float [4, 4] pose of the sensor at the sweep's time.
            timestamp: carried through to the result.
        """
        points = np.asarray(points)
        pose = np.asarray(sensor_to_global, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] < 3 or not np.issubdtype(points.dtype, np.number):
            raise ValueError(f"push: points must be numeric [N, >=3], got {points.shape}")
        if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
            raise ValueError(f"push: sensor_to_global must be a finite [4, 4], got {pose.shape}")
        # Column-major copy: the voxeliser reads one coordinate column at a time.
        self._buffer.append((np.asfortranarray(points[:, :3], dtype=np.float32), pose))
        return self._predict(timestamp)

    def frames(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """The buffered (points, pose) of the input frames, oldest first (newest last)."""
        newest = len(self._buffer) - 1
        picks = [
            max(newest - self.frame_spacing * k, 0) for k in range(self.num_frames - 1, -1, -1)
        ]
        return [self._buffer[i] for i in picks]

    def _predict(self, timestamp: int | None) -> StreamingPrediction:
        t0 = time.perf_counter()
        frames = self.frames()
        global_to_now = np.linalg.inv(frames[-1][1])
        moves = [None if pose is frames[-1][1] else global_to_now @ pose for _, pose in frames]
        t1 = time.perf_counter()
        cells = voxel_cells(
            [pts for pts, _ in frames], self.grid, remove_close=self.remove_close, transforms=moves
        )
        occ = fill_voxels(cells, self.grid)
        height, width, depth = self.grid.shape_xyz
        occupied = np.zeros(height * width, dtype=bool)  # cells of the newest sweep
        occupied[(cells[-1] // depth) % (height * width)] = True
        # [1, T, Z, H, W] whose memory is (T, H, W, Z): the fast path's channels-last input.
        bev = torch.from_numpy(occ).permute(0, 3, 1, 2).unsqueeze(0)
        t2 = time.perf_counter()
        if self._fused is not None:
            disp, cls, state = self._fused(bev)
            t3 = time.perf_counter()
        else:
            out = self.predict(bev.float().contiguous())
            t3 = time.perf_counter()
            disp = suppress_jitter(out.absolute_disp(), out.cls, out.state, **self.postprocess)
            cls, state = out.cls.argmax(dim=1), out.state.argmax(dim=1)
        result = StreamingPrediction(
            disp=disp[0].cpu().numpy(),
            cls=cls[0].cpu().numpy(),
            state=state[0].cpu().numpy(),
            occupied=occupied.reshape(height, width),
            timestamp=timestamp,
            history_complete=len(self._buffer) == self.history,
        )
        t4 = time.perf_counter()
        result.timings = dict(
            zip(STAGES + ("total",), (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t4 - t0), strict=True)
        )
        return result
