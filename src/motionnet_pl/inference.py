"""Fast inference: BatchNorm folding, channels-last layout, torch.compile, bf16 autocast, and a
streaming predictor that takes one LiDAR sweep at a time.

``compile_for_inference(model, ...)`` returns a callable ``bev [B, T, Z, H, W] -> MotionNetOutput``
(fp32 outputs whatever the compute precision) that leaves the given model untouched.
``StreamingPredictor`` keeps a ring buffer of past sweeps, compensates ego motion, voxelises,
runs the fast model and suppresses jitter, timing each stage.
"""

from __future__ import annotations

import contextlib
import copy
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

from motionnet_pl.data.grid import Grid
from motionnet_pl.models.layout import bev_channels_last, to_channels_last
from motionnet_pl.models.output import MotionNetOutput
from motionnet_pl.postprocess import suppress_jitter

PRECISIONS = ("fp32", "bf16")
_CONV_BN = {nn.Conv2d: nn.BatchNorm2d, nn.Conv3d: nn.BatchNorm3d}


# ---------------------------------------------------------------------------- BatchNorm folding
def fold_conv_bn(conv: nn.Conv2d | nn.Conv3d, bn: nn.BatchNorm2d | nn.BatchNorm3d) -> nn.Module:
    """A new convolution equal to ``bn(conv(x))`` with ``bn`` in eval mode (running statistics).

    ``w' = w * gamma / sqrt(var + eps)`` per output channel and
    ``b' = (b - mean) * gamma / sqrt(var + eps) + beta`` (``b = 0`` for a conv without bias).
    The arithmetic is done in float64 and cast back, so the folded weights carry no extra
    rounding beyond the final cast.
    """
    if type(conv) not in _CONV_BN or not isinstance(bn, _CONV_BN[type(conv)]):
        raise TypeError(
            f"fold_conv_bn: expected Conv2d + BatchNorm2d or Conv3d + BatchNorm3d, got "
            f"{type(conv).__name__} + {type(bn).__name__}"
        )
    if bn.num_features != conv.out_channels:
        raise ValueError(
            f"fold_conv_bn: BatchNorm has {bn.num_features} features, conv has "
            f"{conv.out_channels} output channels"
        )
    if bn.running_mean is None or bn.running_var is None:
        raise ValueError("fold_conv_bn: BatchNorm without running statistics cannot be folded")
    dtype = conv.weight.dtype
    w = conv.weight.detach().double()
    b = (
        conv.bias.detach().double()
        if conv.bias is not None
        else torch.zeros(conv.out_channels, dtype=torch.float64, device=w.device)
    )
    gamma = bn.weight.detach().double() if bn.weight is not None else torch.ones_like(b)
    beta = bn.bias.detach().double() if bn.bias is not None else torch.zeros_like(b)
    scale = gamma / torch.sqrt(bn.running_var.double() + bn.eps)
    fused = copy.deepcopy(conv)
    fused.weight = nn.Parameter(
        (w * scale.reshape(-1, *([1] * (w.dim() - 1)))).to(dtype), requires_grad=False
    )
    fused.bias = nn.Parameter(
        ((b - bn.running_mean.double()) * scale + beta).to(dtype), requires_grad=False
    )
    return fused


def fold_batchnorm(model: nn.Module) -> nn.Module:
    """A copy of ``model`` in eval mode with every ``(conv, bn)`` pair folded.

    A pair is a module holding a ``conv`` (Conv2d / Conv3d) and a ``bn`` (BatchNorm2d / 3d)
    attribute whose forward is ``act(bn(conv(x)))``, as ``ConvBnReLU2d`` and
    ``TemporalConvBnReLU`` of ``motionnet_pl.models.blocks`` (STPN and heads); ``bn`` becomes an
    ``nn.Identity``. Returns the copy; ``model`` itself is left unchanged.
    """
    folded = copy.deepcopy(model).eval()
    for module in folded.modules():
        conv, bn = getattr(module, "conv", None), getattr(module, "bn", None)
        if type(conv) in _CONV_BN and isinstance(bn, _CONV_BN[type(conv)]):
            module.conv = fold_conv_bn(conv, bn)
            module.bn = nn.Identity()
    return folded


def count_batchnorm(model: nn.Module) -> int:
    """Number of BatchNorm modules left in ``model``."""
    return sum(isinstance(m, nn.modules.batchnorm._BatchNorm) for m in model.modules())


# --------------------------------------------------------------------------- the fast callable
def bf16_supported() -> bool:
    """Whether this CPU has native bf16 arithmetic (AVX512-BF16 or AMX), per oneDNN."""
    mkldnn = getattr(torch.backends, "mkldnn", None)
    return bool(mkldnn is not None and getattr(mkldnn, "is_available", lambda: False)()) and bool(
        torch.ops.mkldnn._is_mkldnn_bf16_supported()
    )


@dataclass
class InferenceSettings:
    """What ``compile_for_inference`` applied (for reports)."""

    precision: str
    backend: str | None
    channels_last: bool
    fold_bn: bool
    compile: bool
    device: str
    frame_by_frame: bool = False


class _Prepared(nn.Module):
    """The prepared network with the input cast and layout change before it and the fp32,
    contiguous outputs after it, so that ``torch.compile`` fuses them into the first and last
    kernels instead of separate copies."""

    def __init__(self, net: nn.Module, channels_last: bool):
        super().__init__()
        self.net = net
        self.channels_last = channels_last

    def features(self, bev: torch.Tensor) -> MotionNetOutput:
        bev = bev.to(torch.float32)  # uint8 / bool occupancy of the streaming voxeliser
        if self.channels_last:
            bev = bev_channels_last(bev)
        return self.net(bev)

    def forward(self, bev: torch.Tensor) -> MotionNetOutput:
        out = self.features(bev)
        return MotionNetOutput(
            disp=out.disp.float().contiguous(),
            cls=out.cls.float().contiguous(),
            state=out.state.float().contiguous(),
            relative=out.relative,
        )


class _Postprocessed(_Prepared):
    """``bev -> (abs_disp, cls, state)``: the jitter-suppressed absolute displacement
    ``[B, S, 2, H, W]`` (fp32, not necessarily contiguous) and the argmax class and state
    ``[B, H, W]`` (int64), computed in the same graph as the network
    (``postprocess.suppress_jitter``)."""

    def __init__(self, net: nn.Module, channels_last: bool, postprocess: dict):
        super().__init__(net, channels_last)
        self.postprocess = dict(postprocess)

    def forward(self, bev: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        out = self.features(bev)
        cls, state = out.cls.float(), out.state.float()
        disp = out.disp.float()
        if out.relative:
            disp = cumulative_steps(disp)
        disp = suppress_jitter(disp, cls, state, **self.postprocess)
        # Left in the network's channels-last order: a contiguous copy costs ~10 % of the call.
        return disp, cls.argmax(dim=1), state.argmax(dim=1)


def cumulative_steps(rel: torch.Tensor) -> torch.Tensor:
    """``cumsum(rel, dim=1)`` of ``rel [B, S, 2, H, W]`` written as S - 1 additions, in the same
    order: the compiler fuses them into one pass with what follows, where ``torch.cumsum``
    stays a separate, slow library call on a channels-last tensor."""
    acc = rel[:, 0]
    steps = [acc]
    for s in range(1, rel.shape[1]):
        acc = acc + rel[:, s]
        steps.append(acc)
    return torch.stack(steps, dim=1)


class FastPredictor:
    """``__call__(bev [B, T, Z, H, W]) -> MotionNetOutput`` (fp32 tensors) of a prepared copy.

    Built by ``compile_for_inference``; ``module`` is the prepared (folded, re-laid) network
    and ``settings`` says what was applied. ``bev`` may be float, uint8 or bool (occupancy);
    it is cast inside the (compiled) graph. ``postprocessed(...)`` gives a second callable
    that also suppresses jitter and takes the argmax classes in the same graph.
    """

    def __init__(self, module: nn.Module, settings: InferenceSettings):
        self.module = module
        self.settings = settings
        self._forward = self._compiled(_Prepared(module, settings.channels_last))

    def _compiled(self, module: nn.Module) -> Callable:
        if not self.settings.compile:
            return module
        # Static shapes: one graph per input shape (a deployment has one grid). Dynamo's
        # automatic dynamic shapes, after a few shapes in one process, fail under freezing.
        return torch.compile(module, backend=self.settings.backend or "inductor", dynamic=False)

    def _run(self, fn: Callable, bev: torch.Tensor):
        if bev.dim() != 5:
            raise ValueError(f"expected bev [B, T, Z, H, W], got shape {list(bev.shape)}")
        device = torch.device(self.settings.device)
        bev = bev.to(device=device)
        with contextlib.ExitStack() as stack:
            stack.enter_context(torch.inference_mode())
            if self.settings.compile and (self.settings.backend or "inductor") == "inductor":
                # Freezing: weights become constants, BatchNorm-folded convs get prepacked
                # oneDNN weights with their ReLU fused. It is read when a graph compiles (the
                # first call, or a recompile) and only acts without autograd; set per call so
                # that other compiles in the process are unaffected. (It must be the global
                # config: ``torch.compile(options=...)`` does not reach the freezing pass.)
                from torch._inductor import config as inductor_config

                stack.enter_context(inductor_config.patch(freezing=True))
            if self.settings.precision == "bf16":
                stack.enter_context(torch.autocast(device_type=device.type, dtype=torch.bfloat16))
            return fn(bev)

    def __call__(self, bev: torch.Tensor) -> MotionNetOutput:
        return self._run(self._forward, bev)

    def postprocessed(
        self, **postprocess
    ) -> Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
        """``bev -> (abs_disp [B, S, 2, H, W] fp32, cls [B, H, W], state [B, H, W])``: the
        network, ``suppress_jitter(**postprocess)`` and the argmax in one graph (compiled when
        this predictor is)."""
        fn = self._compiled(_Postprocessed(self.module, self.settings.channels_last, postprocess))
        return lambda bev: self._run(fn, bev)

    def __repr__(self) -> str:
        return f"FastPredictor({self.settings})"


def compile_for_inference(
    model: nn.Module,
    precision: str = "fp32",
    backend: str | None = "inductor",
    channels_last: bool = True,
    fold_bn: bool = True,
    compile: bool = True,
    device: str | torch.device | None = None,
    frame_by_frame: bool = False,
) -> FastPredictor:
    """Prepare a copy of ``model`` (``bev [B, T, Z, H, W] -> MotionNetOutput``) for inference.

    Args:
        model: the network; not modified (a copy is folded and re-laid).
        precision: ``"fp32"`` or ``"bf16"`` (autocast to bfloat16: native on CPUs with
            AVX512-BF16 / AMX and on CUDA GPUs; on others it runs, slowly). Outputs are fp32.
        backend: ``torch.compile`` backend (``"inductor"``; on CPU it generates C++ with gcc).
        channels_last: convolution weights and the input in channels-last order (oneDNN's
            native layout on CPU, tensor cores' on GPU).
        fold_bn: fold every BatchNorm into its convolution (``fold_batchnorm``).
        compile: wrap in ``torch.compile``; the first call compiles (tens of seconds on CPU).
            With inductor, freezing (weights as constants, prepacked for oneDNN) is on.
        device: where to run; default: where the model's parameters are.
        frame_by_frame: set ``frame_by_frame`` on every submodule that has the attribute
            (``STPN``: the stem and the first level one frame at a time, same values). On this
            shared 2-core host it is 8-17 % slower while the host is quiet and about 10 %
            faster while other tenants contend for its caches (BENCHMARKS.md), so it is off by
            default: a dedicated deployment machine is the quiet case.

    Tolerances (tests/test_inference.py): fp32 with every option within 1e-4 absolute of
    eager fp32 on the motion output; bf16 within a few 1e-2 on logits and motion of a
    random network, with argmax classes agreeing on >= 99 % of cells.
    """
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    if device is None:
        param = next(model.parameters(), None)
        device = param.device if param is not None else torch.device("cpu")
    device = torch.device(device)
    module = fold_batchnorm(model) if fold_bn else copy.deepcopy(model).eval()
    module = module.to(device)
    for p in module.parameters():
        p.requires_grad_(False)
    if channels_last:
        to_channels_last(module)
    for sub in module.modules():
        if hasattr(sub, "frame_by_frame"):
            sub.frame_by_frame = bool(frame_by_frame)
    settings = InferenceSettings(
        precision=precision,
        backend=backend if compile else None,
        channels_last=channels_last,
        fold_bn=fold_bn,
        compile=compile,
        device=str(device),
        frame_by_frame=bool(frame_by_frame),
    )
    return FastPredictor(module, settings)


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
