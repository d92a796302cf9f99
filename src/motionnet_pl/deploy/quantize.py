"""int8 inference: post-training static quantization calibrated on training clips, through
OpenVINO with NNCF (``backend="openvino"``, the default: the faster on this project's CPUs,
BENCHMARKS.md) or through PyTorch 2 export (PT2E) with torchao's x86 inductor quantizer
(``backend="pt2e"``).

Both quantize the convolutions' weights (per output channel) and activations (per tensor) to
int8 with scales observed on the calibration clips, BatchNorm folded; what a quantizer does not
cover stays in float.

- ``openvino``: the network rewritten as ``deploy.graph.DeploymentGraph`` (frames unrolled,
  absolute motion from the heads' summed weights) is converted (``openvino.convert_model``),
  quantized by ``nncf.quantize`` and compiled for the CPU (oneDNN int8 kernels on VNNI /
  AMX); it runs outside PyTorch, with as many threads as ``torch.get_num_threads()``, and
  takes uint8 occupancy as well as float.
- ``pt2e``: the exported graph with quantize / dequantize pairs; compiled with inductor and
  freezing (``compile_for_inference(precision="int8", int8_backend="pt2e")``) they are lowered to
  oneDNN's int8 kernels; uncompiled, the same graph runs as its fp32 reference.
"""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Callable, Iterable, Iterator
from typing import Any

import numpy as np
import torch
from torch import nn

from motionnet_pl.deploy.graph import DeploymentGraph
from motionnet_pl.errors import UserError
from motionnet_pl.models.output import MotionNetOutput
from motionnet_pl.models.postprocess import JitterSettings
from motionnet_pl.utils import hardware

CALIBRATION_CLIPS = 64  # clips observed by default (BENCHMARKS.md: 16 left int8 further from fp32)

BACKENDS = ("openvino", "pt2e")
_LIBRARIES = {"openvino": ("openvino", "nncf"), "pt2e": ("torchao.quantization.pt2e",)}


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


def check_int8_available(device: torch.device | str = "cpu", backend: str = "openvino") -> None:
    """Raise ``Int8Error`` naming what is missing (a CPU device, VNNI / AMX, the backend's
    library) and which precision to use instead."""
    if backend not in BACKENDS:
        raise Int8Error(f"int8 backend {backend!r}: expected one of {', '.join(BACKENDS)}")
    device = torch.device(device)
    if device.type != "cpu":
        raise Int8Error(
            f"precision=int8: a CPU path (oneDNN's int8 kernels); on {device.type} use "
            f"precision=auto ({hardware.auto_inference_precision(device)} there) or fp32"
        )
    if not int8_cpu_features():
        raise Int8Error(
            f"precision=int8 needs a CPU with AVX512-VNNI, AVX-VNNI or AMX-INT8; this one "
            f"({hardware.cpu_name()}) has none (oneDNN then halves the int8 weights against "
            "16-bit saturation, and int8 missed the 1 % accuracy bound: BENCHMARKS.md, AVX2 "
            f"host); use precision=auto ({hardware.auto_inference_precision('cpu')} here)"
        )
    import importlib.util

    for module in _LIBRARIES[backend]:
        try:
            found = importlib.util.find_spec(module) is not None
        except ImportError:  # a dotted name whose parent is missing
            found = False
        if not found:
            package = module.split(".")[0]
            raise Int8Error(
                f"precision=int8 with backend {backend} needs {package}: pip install "
                f"'motionnet-pl[int8]' (or pip install {package}); else use precision=auto"
            )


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
            "train split of the cache the model was trained on); without it use precision=auto"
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
    """``bev [B, T, Z, H, W] -> MotionNetOutput``: the PT2E-quantized graph of a network.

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


class OpenVINONetwork(nn.Module):
    """``bev [B, T, Z, H, W] -> MotionNetOutput`` (absolute ``disp``, ``relative`` False): a
    network quantized and compiled by OpenVINO. Not traceable by ``torch.compile``: run it
    eagerly.

    ``quantized``: the ``openvino.Model`` of ``deploy.graph.DeploymentGraph(net)``, quantized;
    compiled for float input and, on first use, for uint8 / bool occupancy (the streaming
    voxeliser's), which then skips the float input's quantization (the occupancy is 0 / 1,
    exact in uint8).
    """

    takes_occupancy = True  # ``FastPredictor`` hands it uint8 occupancy uncast

    def __init__(self, quantized: Any, future_steps: int) -> None:
        super().__init__()
        self.quantized = quantized
        self.future_steps = future_steps
        self._compiled: dict[str, Any] = {"float": _compile_openvino(quantized)}

    def _graph(self, bev: torch.Tensor) -> tuple[Any, np.ndarray]:
        if bev.dtype in (torch.uint8, torch.bool):
            kind, array = "uint8", bev.to(torch.uint8)
        else:
            kind, array = "float", bev.to(torch.float32)
        if kind not in self._compiled:
            import openvino as ov
            from openvino.preprocess import PrePostProcessor

            ppp = PrePostProcessor(self.quantized.clone())
            ppp.input(0).tensor().set_element_type(ov.Type.u8)
            self._compiled[kind] = _compile_openvino(ppp.build())
        return self._compiled[kind], array.detach().cpu().contiguous().numpy()

    def _outputs(self, bev: torch.Tensor) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The graph's outputs on ``bev`` (fresh arrays): ``disp [B, S, 2, H, W]``, ``cls``,
        ``state``."""
        compiled, array = self._graph(bev)
        out = compiled(array)
        disp = out[0]
        return disp.reshape(disp.shape[0], self.future_steps, 2, *disp.shape[2:]), out[1], out[2]

    def forward(self, bev: torch.Tensor) -> MotionNetOutput:
        disp, cls, state = (torch.from_numpy(x) for x in self._outputs(bev))
        return MotionNetOutput(disp=disp, cls=cls, state=state, relative=False)

    def postprocessed(
        self, jitter: JitterSettings
    ) -> Callable[[torch.Tensor], tuple[torch.Tensor, ...]]:
        """``bev -> (abs_disp [B, S, 2, H, W], cls [B, H, W], state [B, H, W])``: the network
        (whose motion is absolute already), then the rules of ``suppress_jitter`` and the
        argmax in numpy on its outputs. (PyTorch's kernels here ran 40 ms where numpy's take 2
        to 5: its thread pool and OpenVINO's contend for the cores.) ``argmax != 0`` is
        written as "another logit is larger than logit 0", which is the same with ties."""
        use_class, use_state, min_norm = jitter.use_class, jitter.use_state, jitter.min_norm

        def run(bev: torch.Tensor) -> tuple[torch.Tensor, ...]:
            disp, cls, state = self._outputs(bev)
            keep = np.ones((disp.shape[0], *disp.shape[3:]), dtype=bool)
            if use_class:
                keep &= cls[:, 1:].max(axis=1) > cls[:, 0]
            if use_state:
                keep &= state[:, 1:].max(axis=1) > state[:, 0]
            if min_norm is not None:
                last = disp[:, -1]
                keep &= np.sqrt(last[:, 0] * last[:, 0] + last[:, 1] * last[:, 1]) > min_norm
            disp *= keep[:, None, None]
            labels = (torch.from_numpy(x.argmax(axis=1)) for x in (cls, state))
            return (torch.from_numpy(disp), *labels)

        return run


def quantize_int8(
    net: nn.Module,
    calibration: Iterable[Any] | torch.Tensor,
    shape: tuple[int, int, int, int] | None = None,
    limit: int = CALIBRATION_CLIPS,
    layout: Callable[[torch.Tensor], torch.Tensor] | None = None,
    backend: str = "openvino",
) -> nn.Module:
    """The int8 version of ``net`` (eval mode, BatchNorm folded or not), calibrated on up to
    ``limit`` clips of ``calibration`` (``calibration_inputs``; ``shape`` the ``(T, Z, H, W)``
    the clips must have): an ``OpenVINONetwork`` (``backend="openvino"``) or an
    ``Int8Network`` (``"pt2e"``). ``net`` is left unchanged.

    ``layout`` (pt2e): the memory layout the caller will feed (``models.layout.bev_channels_last``
    when the prepared copy is channels-last), applied to every calibration clip and to the
    export's example (the first clip, twice, so the batch size stays free). OpenVINO takes
    contiguous input whatever the caller's layout.
    """
    check_int8_available("cpu", backend)
    inputs = calibration_inputs(calibration, shape, limit)
    net = net.eval()
    with torch.no_grad():
        probe = net(inputs[0][:1])
    if backend == "openvino":
        return OpenVINONetwork(_openvino_int8(DeploymentGraph(net), inputs), probe.disp.shape[1])
    return Int8Network(_pt2e_int8(net, inputs, layout or (lambda bev: bev)), bool(probe.relative))


def _openvino_int8(graph: nn.Module, inputs: list[torch.Tensor]) -> Any:
    """``nncf.quantize`` of the converted ``graph`` (``bev -> tuple of tensors``, float input):
    the ``openvino.Model``.

    Activation ranges from NNCF's histogram estimator (the range that minimises the
    quantization error, as PT2E's histogram observer), without NNCF's bias correction: on
    ``make train``'s model both bring the test metrics closer to fp32 than the min-max ranges
    with fast bias correction (BENCHMARKS.md, "Deployment")."""
    with _quiet():
        import nncf
        import openvino as ov
        from nncf.quantization.advanced_parameters import AdvancedQuantizationParameters
        from nncf.quantization.range_estimator import RangeEstimatorParametersSet

        nncf.set_log_level(40)  # errors only: its progress bars would flood the app's output
        example = torch.cat([inputs[0][:1]] * 2).contiguous()
        with torch.no_grad():
            model = ov.convert_model(
                graph.eval(),
                example_input=example,
                input=[(-1, *example.shape[1:])],  # batch size free
            )
        data = [bev.contiguous().numpy() for bev in inputs]
        advanced = AdvancedQuantizationParameters(
            activations_range_estimator_params=RangeEstimatorParametersSet.HISTOGRAM,
            disable_bias_correction=True,
        )
        return nncf.quantize(
            model, nncf.Dataset(data), subset_size=len(data), advanced_parameters=advanced
        )


def _compile_openvino(model: Any) -> Any:
    """``model`` compiled for this CPU, for latency, with as many threads as PyTorch uses."""
    import openvino as ov

    config = {
        "PERFORMANCE_HINT": "LATENCY",
        "INFERENCE_NUM_THREADS": max(1, torch.get_num_threads()),
    }
    return ov.Core().compile_model(model, "CPU", config)


def _pt2e_int8(
    net: nn.Module, inputs: list[torch.Tensor], layout: Callable[[torch.Tensor], torch.Tensor]
) -> nn.Module:
    """The PT2E flow: export (batch left free), prepare with the x86 inductor quantizer,
    observe the calibration clips, convert."""
    with _quiet():
        import torchao.quantization.pt2e.quantizer.x86_inductor_quantizer as x86q
        from torchao.quantization.pt2e.quantize_pt2e import convert_pt2e, prepare_pt2e

        with torch.no_grad():
            # Traced at batch 2: an example of batch 1 would pin the batch size to 1.
            example = layout(torch.cat([inputs[0][:1]] * 2))
            exported = torch.export.export(
                _Tupled(net), (example,), dynamic_shapes=({0: torch.export.Dim.AUTO},)
            ).module()
            quantizer = x86q.X86InductorQuantizer()
            quantizer.set_global(x86q.get_default_x86_inductor_quantization_config())
            prepared = prepare_pt2e(exported, quantizer)
            for bev in inputs:
                prepared(layout(bev))
            return convert_pt2e(prepared)
