"""Streaming prediction: one sweep in, the BEV prediction of the newest frame out, with the
past frames kept voxelised."""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

from motionnet_pl.data import bev as voxeliser
from motionnet_pl.data.clips import ClipSettings
from motionnet_pl.data.grid import Grid
from motionnet_pl.deploy.fast import FastPredictor, compile_for_inference
from motionnet_pl.models.output import MotionNetOutput
from motionnet_pl.models.postprocess import JitterSettings, suppress_jitter
from motionnet_pl.utils.moved import moved_names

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
    |y| < ``remove_close``, voxelises every frame (``data.bev.voxel_cells``, the voxeliser of
    the preprocessing), runs the model and suppresses jitter (``postprocess.suppress_jitter``).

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
        settings: the clip settings the model was trained on (``ClipSettings``: its grid,
            ``num_frames`` and ``frame_spacing``; e.g. ``ClipSettings.from_config`` of the data
            config a checkpoint carries); None: the defaults.
        grid, num_frames, frame_spacing: replace those fields of ``settings``.
        remove_close: half-side of the ego square to drop, metres (None: keep all).
        postprocess: jitter suppression (``JitterSettings`` or its mapping; None: defaults).
        fast: ``compile_for_inference`` keyword arguments when ``model`` is an ``nn.Module``.
    """

    def __init__(
        self,
        model: nn.Module | Callable[[torch.Tensor], MotionNetOutput],
        settings: ClipSettings | None = None,
        remove_close: float | None = voxeliser.EGO_SQUARE,
        postprocess: JitterSettings | dict | None = None,
        fast: dict | None = None,
        grid: Grid | None = None,
        num_frames: int | None = None,
        frame_spacing: int | None = None,
    ):
        changes = {"grid": grid, "num_frames": num_frames, "frame_spacing": frame_spacing}
        self.settings = (settings or ClipSettings()).replace(
            **{k: v for k, v in changes.items() if v is not None}
        )
        self.grid = self.settings.grid
        self.num_frames = self.settings.num_frames
        self.frame_spacing = self.settings.frame_spacing
        self.remove_close = remove_close
        self.postprocess = JitterSettings.from_config(postprocess)
        if isinstance(model, nn.Module):
            self.predict = compile_for_inference(model, **dict(fast or {}))
        else:
            self.predict = model
        # A FastPredictor runs the network, jitter suppression and argmax as one graph.
        self._fused = (
            self.predict.postprocessed(self.postprocess)
            if isinstance(self.predict, FastPredictor)
            else None
        )
        # The voxels in the memory order the model takes: channels-last for the fast path's
        # re-laid network, the planar [T, Z, H, W] for the rest (OpenVINO's int8 graph too).
        self._planar = not (
            isinstance(self.predict, FastPredictor) and self.predict.settings.channels_last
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
        cells = voxeliser.voxel_cells(
            [pts for pts, _ in frames],
            self.grid,
            remove_close=self.remove_close,
            transforms=moves,
            planar=self._planar,
        )
        occ = voxeliser.fill_voxels(cells, self.grid, planar=self._planar)
        height, width, depth = self.grid.shape_xyz
        occupied = np.zeros(height * width, dtype=bool)  # cells of the newest sweep
        newest = cells[-1] if self._planar else cells[-1] // depth
        occupied[newest % (height * width)] = True
        # [1, T, Z, H, W], planar or with the memory (T, H, W, Z) of the channels-last input
        bev = torch.from_numpy(occ if self._planar else occ.transpose(0, 3, 1, 2))[None]
        t2 = time.perf_counter()
        if self._fused is not None:
            disp, cls, state = self._fused(bev)
            t3 = time.perf_counter()
        else:
            out = self.predict(bev.float().contiguous())
            t3 = time.perf_counter()
            disp = suppress_jitter(
                out.absolute_disp(), out.cls, out.state, **self.postprocess.as_kwargs()
            )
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


# The voxeliser lived here before it became the preprocessing's too (one release, with a
# DeprecationWarning).
__getattr__ = moved_names(__name__)
