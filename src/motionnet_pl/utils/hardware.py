"""What the machine a job lands on can do, for the choices that depend on it: which numeric
precision is fast there (``precision="auto"`` in inference, ``speed.precision=auto`` in
training) and the warning when an explicit choice is emulated.

bf16 is fast only where the hardware does bf16 arithmetic: on CPUs with AVX512-BF16 or AMX
(oneDNN's test, ``torch.ops.mkldnn._is_mkldnn_bf16_supported``) and on CUDA GPUs that support
it. Elsewhere (an AVX2-only CPU such as AMD Zen 3) oneDNN emulates it, and a bf16 convolution
runs 16-80x slower than the fp32 one (BENCHMARKS.md, "AVX2 host").
"""

from __future__ import annotations

import functools
import platform
from pathlib import Path

import torch


class SlowPrecisionWarning(UserWarning):
    """An explicitly chosen precision that this hardware only emulates."""


@functools.cache
def cpu_name() -> str:
    """The CPU's model name (``/proc/cpuinfo``; else ``platform.processor()``)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown CPU"


def native_bf16(device: str | torch.device = "cpu") -> bool:
    """Whether ``device`` does bf16 arithmetic natively (CPU: AVX512-BF16 or AMX, per oneDNN;
    CUDA: ``torch.cuda.is_bf16_supported``); False for other device types."""
    kind = torch.device(device).type
    if kind == "cpu":
        mkldnn = getattr(torch.backends, "mkldnn", None)
        return bool(mkldnn is not None and mkldnn.is_available()) and bool(
            torch.ops.mkldnn._is_mkldnn_bf16_supported()
        )
    if kind == "cuda":
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    return False


def device_kind(accelerator: object) -> str:
    """The device type a Lightning ``accelerator`` value runs on: ``"cuda"``, ``"mps"`` or
    ``"cpu"`` (``"auto"``: CUDA if present, else MPS if present, else the CPU)."""
    name = str(accelerator or "auto").lower()
    if name in ("gpu", "cuda"):
        return "cuda"
    if name == "mps":
        return "mps"
    if name == "auto":
        if torch.cuda.is_available():
            return "cuda"
        mps = getattr(torch.backends, "mps", None)
        if mps is not None and mps.is_available():
            return "mps"
    return "cpu"


def auto_inference_precision(device: str | torch.device) -> str:
    """``compile_for_inference``'s ``precision="auto"``: ``"bf16"`` where ``device`` has
    native bf16, else ``"fp32"``."""
    return "bf16" if native_bf16(device) else "fp32"


def auto_training_precision(kind: str) -> str:
    """Lightning's precision for ``speed.precision=auto`` on a device type: ``bf16-mixed``
    where bf16 is native, ``16-mixed`` on a CUDA GPU without bf16, else ``32-true``."""
    if native_bf16(kind):
        return "bf16-mixed"
    return "16-mixed" if kind == "cuda" and torch.cuda.is_available() else "32-true"


def emulated_bf16_message(what: str, instead: str) -> str:
    """One line for ``what`` (e.g. ``"precision=bf16"``) chosen on a CPU without native bf16,
    naming ``instead`` (the setting that picks the fast precision)."""
    return (
        f"{what} on a CPU without native bf16 ({cpu_name()}: no AVX512-BF16 or AMX): oneDNN "
        f"emulates it, 10x or more slower than fp32 (BENCHMARKS.md); use {instead}"
    )
