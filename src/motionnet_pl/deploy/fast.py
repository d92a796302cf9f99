"""Fast inference: BatchNorm folding, channels-last layout, torch.compile, bf16 autocast, and a
streaming predictor that takes one LiDAR sweep at a time.

``compile_for_inference(model, ...)`` returns a callable ``bev [B, T, Z, H, W] -> MotionNetOutput``
(fp32 outputs whatever the compute precision) that leaves the given model untouched.
``deploy.streaming.StreamingPredictor`` runs it one sweep at a time.
"""

from __future__ import annotations

import contextlib
import copy
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from motionnet_pl.models.layout import bev_channels_last, to_channels_last
from motionnet_pl.models.output import MotionNetOutput
from motionnet_pl.models.postprocess import JitterSettings, suppress_jitter
from motionnet_pl.utils import hardware

PRECISIONS = ("auto", "fp32", "bf16", "int8")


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
    ``TemporalConvBnReLU`` of ``motionnet_pl.models.blocks`` (STPN, LSTM and heads), or a conv
    followed by its BatchNorm in an ``nn.Sequential`` (as plugin backbones write them); ``bn``
    becomes an ``nn.Identity``. Any other BatchNorm is left as it is. Returns the copy;
    ``model`` itself is left unchanged.
    """
    folded = copy.deepcopy(model).eval()
    for module in folded.modules():
        conv, bn = getattr(module, "conv", None), getattr(module, "bn", None)
        if type(conv) in _CONV_BN and isinstance(bn, _CONV_BN[type(conv)]):
            module.conv = fold_conv_bn(conv, bn)
            module.bn = nn.Identity()
        if type(module) is nn.Sequential:  # its forward is its children in order
            children = list(module)
            for i, (conv, bn) in enumerate(zip(children, children[1:], strict=False)):
                if type(conv) in _CONV_BN and isinstance(bn, _CONV_BN[type(conv)]):
                    module[i], module[i + 1] = fold_conv_bn(conv, bn), nn.Identity()
    return folded


def count_batchnorm(model: nn.Module) -> int:
    """Number of BatchNorm modules left in ``model``."""
    return sum(isinstance(m, nn.modules.batchnorm._BatchNorm) for m in model.modules())


# --------------------------------------------------------------------------- the fast callable
def bf16_supported() -> bool:
    """Whether this CPU has native bf16 arithmetic (AVX512-BF16 or AMX), per oneDNN."""
    return hardware.native_bf16("cpu")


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

    def __init__(self, net: nn.Module, channels_last: bool, postprocess: JitterSettings):
        super().__init__(net, channels_last)
        self.postprocess = postprocess.as_kwargs()

    def forward(self, bev: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        out = self.features(bev)
        cls, state = out.cls.float(), out.state.float()
        disp = out.disp.float()
        if out.relative:
            disp = cumulative_steps(disp)
        disp = suppress_jitter(disp, cls, state, **self.postprocess)
        # Left in the network's channels-last order: a contiguous copy would be a pass of its own.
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
        # A network that takes the occupancy as it is given (OpenVINO's, which has a uint8
        # entry) and gives contiguous fp32 outputs is called directly.
        if getattr(module, "takes_occupancy", False):
            self._forward = module
        else:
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
        self, settings: JitterSettings | None = None, **postprocess
    ) -> Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
        """``bev -> (abs_disp [B, S, 2, H, W] fp32, cls [B, H, W], state [B, H, W])``: the
        network, ``suppress_jitter`` (``settings``, or its fields as keywords) and the argmax
        in one graph (compiled when this predictor is)."""
        jitter = JitterSettings.from_config(settings or postprocess)
        postprocessed = getattr(self.module, "postprocessed", None)
        if postprocessed is not None:  # OpenVINO int8: its graph, then the rest in torch
            fn = postprocessed(jitter)
            return lambda bev: self._run(fn, bev)
        fn = self._compiled(_Postprocessed(self.module, self.settings.channels_last, jitter))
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
    calibration: Any = None,
    calibration_clips: int | None = None,
    input_shape: tuple[int, int, int, int] | None = None,
    int8_backend: str = "openvino",
) -> FastPredictor:
    """Prepare a copy of ``model`` (``bev [B, T, Z, H, W] -> MotionNetOutput``) for inference.

    Args:
        model: the network; not modified (a copy is folded and re-laid).
        precision: ``"fp32"``, ``"bf16"`` (autocast to bfloat16: native on CPUs with
            AVX512-BF16 / AMX and on CUDA GPUs; elsewhere emulated, 10x or more slower than
            fp32, with a ``SlowPrecisionWarning``), ``"auto"`` (bf16 where it is native,
            else fp32; ``settings.precision`` says which) or ``"int8"``. Outputs are fp32.
        backend: ``torch.compile`` backend (``"inductor"``; on CPU it generates C++ with gcc).
        channels_last: convolution weights and the input in channels-last order (oneDNN's
            native layout on CPU, tensor cores' on GPU).
        fold_bn: fold every BatchNorm into its convolution (``fold_batchnorm``).
        compile: wrap in ``torch.compile``; the first call compiles.
            With inductor, freezing (weights as constants, prepacked for oneDNN) is on.
        device: where to run; default: where the model's parameters are.
        frame_by_frame: set ``frame_by_frame`` on every submodule that has the attribute
            (``STPN``: the stem and the first level one frame at a time, same values). On a
            shared host it is slower while the host is quiet and faster while other tenants
            contend for its caches (BENCHMARKS.md), so it is off by default: a dedicated
            deployment machine is the quiet case.
        calibration: with ``precision="int8"``, the clips that calibrate the quantization
            (``deploy.quantize.calibration_inputs``: a BEV tensor, or an iterable of tensors
            or of batches with ``bev``, e.g. a train DataLoader of the model's cache).
        calibration_clips: how many clips of ``calibration`` are observed (default
            ``deploy.quantize.CALIBRATION_CLIPS``).
        input_shape: ``(T, Z, H, W)`` the model takes (its grid and frames), when known: a
            calibration clip of another shape is refused by name.
        int8_backend: ``"openvino"`` (OpenVINO + NNCF; runs outside PyTorch, so ``compile``
            and ``channels_last`` do not apply to it) or ``"pt2e"`` (torchao's PT2E flow,
            lowered to oneDNN int8 kernels by ``compile``).

    ``precision="int8"``: post-training static quantization (``deploy.quantize.quantize_int8``)
    of the folded, re-laid copy; with ``compile`` its convolutions run as oneDNN int8 kernels.
    A CPU without VNNI / AMX, a GPU, no calibration data or clips of another grid: one line
    (``deploy.quantize.Int8Error``) naming what is missing and the precision to use.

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
    if precision == "auto":
        precision = hardware.auto_inference_precision(device)
    elif precision == "bf16" and device.type == "cpu" and not hardware.native_bf16("cpu"):
        warnings.warn(
            hardware.emulated_bf16_message("precision=bf16", 'precision="auto" (fp32 here)'),
            hardware.SlowPrecisionWarning,
            stacklevel=2,
        )
    if precision == "int8":
        from motionnet_pl.deploy.quantize import (
            CALIBRATION_CLIPS,
            check_int8_available,
            quantize_int8,
        )

        check_int8_available(device, int8_backend)
        if int8_backend == "openvino":
            compile = channels_last = False  # OpenVINO compiles its own graph
    module = fold_batchnorm(model) if fold_bn else copy.deepcopy(model).eval()
    module = module.to(device)
    for p in module.parameters():
        p.requires_grad_(False)
    if channels_last:
        to_channels_last(module)
    for sub in module.modules():
        if hasattr(sub, "frame_by_frame"):
            sub.frame_by_frame = bool(frame_by_frame)
    if precision == "int8":
        # Calibrated in the layout ``_Prepared`` will feed the quantized copy.
        module = quantize_int8(
            module,
            calibration,
            input_shape,
            limit=calibration_clips or CALIBRATION_CLIPS,
            layout=bev_channels_last if channels_last else None,
            backend=int8_backend,
        )
    settings = InferenceSettings(
        precision=precision,
        backend=("openvino" if precision == "int8" and int8_backend == "openvino" else None)
        or (backend if compile else None),
        channels_last=channels_last,
        fold_bn=fold_bn,
        compile=compile,
        device=str(device),
        frame_by_frame=bool(frame_by_frame),
    )
    return FastPredictor(module, settings)
