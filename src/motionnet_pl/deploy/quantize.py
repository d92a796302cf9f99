"""int8 inference: post-training static quantization through PyTorch 2 export (PT2E) with the x86
inductor quantizer of torchao, calibrated on training clips.

``quantize_int8(net, calibration)`` returns an ``Int8Network``: the exported graph with its
convolutions' weights (per output channel) and activations (per tensor) quantized to int8 and
their scales observed on the calibration clips; BatchNorm folded, what the quantizer does not
annotate (3-D convolutions of the temporal blocks, the heads' last layers where they are not
followed by a quantized consumer) stays fp32. Compiled with inductor and freezing
(``compile_for_inference(precision="int8")``), the quantize / dequantize pairs around each
convolution are lowered to oneDNN's int8 kernels (VNNI / AMX on x86); uncompiled, the same graph
runs as its fp32 reference (each quantized tensor rounded to its int8 grid), slowly.
"""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Callable, Iterable, Iterator
from typing import Any

import torch
from torch import nn

from motionnet_pl.errors import UserError
from motionnet_pl.models.output import MotionNetOutput

CALIBRATION_CLIPS = 16  # clips observed by default (the scales settle within a few)


class Int8Error(UserError, ValueError):
    """int8 cannot be used here (CPU, library, calibration data): one line saying why."""


# ------------------------------------------------------------------------------- availability
def int8_cpu_features() -> list[str]:
    """The int8 dot-product instruction sets this CPU has, as oneDNN uses them (``amx_int8``,
    ``vnni``: AVX512-VNNI or AVX-VNNI)."""
    found = []
    cpu = getattr(torch, "cpu", None)
    if cpu is not None and getattr(cpu, "_is_amx_tile_supported", lambda: False)():
        found.append("amx_int8")
    if cpu is not None and getattr(cpu, "_is_vnni_supported", lambda: False)():
        found.append("vnni")
    return found


def check_int8_available(device: torch.device | str = "cpu") -> None:
    """Raise ``Int8Error`` naming what is missing (a CPU device, VNNI / AMX, torchao) and
    which precision to use instead."""
    device = torch.device(device)
    if device.type != "cpu":
        raise Int8Error(
            f"precision=int8: a CPU path (oneDNN's int8 kernels); on {device.type} use "
            "precision=bf16 (or fp32)"
        )
    if not int8_cpu_features():
        raise Int8Error(
            "precision=int8 needs a CPU with AVX512-VNNI, AVX-VNNI or AMX-INT8 (this one has "
            "none: int8 would be slower than float here); use precision=bf16 where the CPU has "
            "AVX512-BF16 or AMX, else precision=fp32"
        )
    try:
        import torchao.quantization.pt2e  # noqa: F401
    except ImportError:
        raise Int8Error(
            "precision=int8 needs torchao (PyTorch's quantization library): "
            "pip install 'motionnet-pl[int8]' (or pip install torchao); else use precision=bf16"
        ) from None


# ------------------------------------------------------------------------------ calibration
def _named_inputs(calibration: Any) -> Iterator[tuple[str, torch.Tensor]]:
    """``(name, bev [B, T, Z, H, W])`` of a calibration source: one tensor (a batch, or one clip
    ``[T, Z, H, W]``), or an iterable of tensors or of batches (mappings with ``bev`` and,
    when the DataLoader of a cache gives it, ``clip_id``)."""
    if isinstance(calibration, torch.Tensor):
        calibration = [calibration]
    for i, item in enumerate(calibration):
        name = f"#{i}"
        if isinstance(item, dict):
            ids = item.get("clip_id")
            if ids is not None:
                name = str(ids[0] if isinstance(ids, list | tuple) else ids)
            item = item.get("bev")
        if not isinstance(item, torch.Tensor):
            raise Int8Error(
                f"calibration item {name}: expected a BEV tensor [B, T, Z, H, W] or a batch "
                f"with 'bev', got {type(item).__name__}"
            )
        yield name, item[None] if item.dim() == 4 else item


def calibration_inputs(
    calibration: Any, shape: tuple[int, int, int, int] | None, limit: int = CALIBRATION_CLIPS
) -> list[torch.Tensor]:
    """Up to ``limit`` clips of ``calibration`` (see ``_named_inputs``) as float BEV batches.

    ``shape``: the ``(T, Z, H, W)`` the network takes; a clip of another grid or frame count is
    refused by name. No clip at all: ``Int8Error`` saying what to give.
    """
    if calibration is None:
        raise Int8Error(
            "precision=int8 needs calibration data (calibration=: training clips, e.g. the "
            "train split of the cache the model was trained on); without it use precision=bf16"
        )
    out: list[torch.Tensor] = []
    seen = 0
    for name, bev in _named_inputs(calibration):
        if bev.dim() != 5:
            raise Int8Error(
                f"calibration clip {name}: expected bev [B, T, Z, H, W], got shape "
                f"{list(bev.shape)}"
            )
        if shape is not None and tuple(bev.shape[1:]) != tuple(shape):
            t, z, h, w = bev.shape[1:]
            raise Int8Error(
                f"calibration clip {name}: {t} frames of {z} x {h} x {w} cells (Z x H x W); the "
                f"model takes {shape[0]} frames of {shape[1]} x {shape[2]} x {shape[3]}: "
                "calibrate on clips of its own grid"
            )
        out.append(bev.float())
        seen += bev.shape[0]
        if seen >= limit:
            break
    if not out:
        raise Int8Error("precision=int8: the calibration data holds no clip")
    return out


# ------------------------------------------------------------------------------- the network
class _Tupled(nn.Module):
    """``bev -> (disp, cls, state)``: the network's output as a tuple, for ``torch.export``."""

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, bev: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        out = self.net(bev)
        return out.disp, out.cls, out.state


class Int8Network(nn.Module):
    """``bev [B, T, Z, H, W] -> MotionNetOutput``: the quantized graph of a network.

    ``graph``: the converted PT2E graph module (``bev -> (disp, cls, state)``); ``relative``:
    whether the network's ``disp`` are per-step offsets (its ``MotionNetOutput.relative``).
    """

    def __init__(self, graph: nn.Module, relative: bool) -> None:
        super().__init__()
        self.graph = graph
        self.relative = relative

    def forward(self, bev: torch.Tensor) -> MotionNetOutput:
        disp, cls, state = self.graph(bev)
        return MotionNetOutput(disp=disp, cls=cls, state=state, relative=self.relative)


@contextlib.contextmanager
def _quiet() -> Iterator[None]:
    # torchao warns about its CUDA-only kernels and deprecated pytree registrations on import.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        yield


def quantize_int8(
    net: nn.Module,
    calibration: Iterable[Any] | torch.Tensor,
    shape: tuple[int, int, int, int] | None = None,
    limit: int = CALIBRATION_CLIPS,
    layout: Callable[[torch.Tensor], torch.Tensor] | None = None,
) -> Int8Network:
    """The int8 (PT2E, x86 inductor quantizer) version of ``net`` (eval mode, BatchNorm folded
    or not), calibrated on up to ``limit`` clips of ``calibration`` (``calibration_inputs``;
    ``shape`` the ``(T, Z, H, W)`` the clips must have). ``net`` is left unchanged.

    ``layout``: the memory layout the caller will feed (``models.layout.bev_channels_last``
    when the prepared copy is channels-last), applied to every calibration clip and to the
    export's example (the first clip, twice, so the batch size stays free).
    """
    check_int8_available("cpu")
    layout = layout or (lambda bev: bev)
    inputs = [layout(bev) for bev in calibration_inputs(calibration, shape, limit)]
    with _quiet():
        import torchao.quantization.pt2e.quantizer.x86_inductor_quantizer as x86q
        from torchao.quantization.pt2e.quantize_pt2e import convert_pt2e, prepare_pt2e

        net = net.eval()
        with torch.no_grad():
            relative = bool(net(inputs[0][:1]).relative)
            # Traced at batch 2: an example of batch 1 would pin the batch size to 1.
            example = layout(torch.cat([inputs[0][:1]] * 2))
            # Batch size left free: the test loop and the streaming predictor give 1, a
            # benchmark or a cache reader more.
            exported = torch.export.export(
                _Tupled(net),
                (example,),
                dynamic_shapes=({0: torch.export.Dim.AUTO},),
            ).module()
            quantizer = x86q.X86InductorQuantizer()
            quantizer.set_global(x86q.get_default_x86_inductor_quantization_config())
            prepared = prepare_pt2e(exported, quantizer)
            for bev in inputs:
                prepared(bev)
            graph = convert_pt2e(prepared)
    return Int8Network(graph, relative)
