"""``motionnet-export``: a MotionNet network as TorchScript or ONNX, checked against eager.

The exported graph takes ``bev [B, T, Z, H, W]`` float32 and returns the tuple
``(disp [B, 20, 2, H, W], cls [B, 5, H, W], state [B, 2, H, W])`` (the fields of
``MotionNetOutput``, in that order); BatchNorm is folded into the convolutions first
(``inference.fold_batchnorm``) unless ``--no-fold-bn``. After writing, the file is loaded back
(``torch.jit.load`` / onnxruntime) and its outputs compared with the eager fp32 network on a
random occupancy input; a difference above the tolerance is an error.

    motionnet-export --ckpt model.pth --format onnx --out motionnet.onnx
    motionnet-export --random-init --format torchscript --out motionnet.pt --grid 64
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from motionnet_pl.data.clips import DEFAULT_CLIP
from motionnet_pl.deploy.fast import fold_batchnorm
from motionnet_pl.errors import ArgumentParser, friendly_errors

FORMATS = ("torchscript", "onnx")
OUTPUT_NAMES = ("disp", "cls", "state")
DEFAULT_ATOL = 1e-4


class TupleOutput(nn.Module):
    """``bev -> (disp, cls, state)``: the network with a plain tuple output, for tracing."""

    def __init__(self, net: nn.Module):
        super().__init__()
        self.net = net

    def forward(self, bev: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        out = self.net(bev)
        return out.disp, out.cls, out.state


def example_input(
    num_frames: int = DEFAULT_CLIP.num_frames,
    height_bins: int = DEFAULT_CLIP.grid.Z,
    size: int = DEFAULT_CLIP.grid.H,
    batch: int = 1,
    seed: int = 0,
    width: int | None = None,
) -> torch.Tensor:
    """A random occupancy ``bev [batch, T, Z, size, width or size]`` (about 1 % of voxels set)."""
    gen = torch.Generator().manual_seed(seed)
    shape = (batch, num_frames, height_bins, size, size if width is None else width)
    return (torch.rand(shape, generator=gen) < 0.01).float()


def export_torchscript(net: nn.Module, path: str | Path, example: torch.Tensor) -> Path:
    """Trace ``TupleOutput(net)`` on ``example`` and save it (``torch.jit.save``)."""
    path = Path(path)
    with torch.no_grad():
        traced = torch.jit.trace(TupleOutput(net).eval(), example, check_trace=False)
    traced.save(str(path))
    return path


def export_onnx(net: nn.Module, path: str | Path, example: torch.Tensor, opset: int = 17) -> Path:
    """Export ``TupleOutput(net)`` to ONNX; the input shape, batch included, is ``example``'s
    (the per-frame folding of the batch and time axes is traced with fixed sizes).

    Uses the TorchScript-based exporter (``dynamo=False``): the graph is a plain conv net and
    that exporter needs no extra packages.
    """
    path = Path(path)
    with torch.no_grad():
        torch.onnx.export(
            TupleOutput(net).eval(),
            (example,),
            str(path),
            input_names=["bev"],
            output_names=list(OUTPUT_NAMES),
            opset_version=opset,
            dynamo=False,
        )
    return path


def run_exported(path: str | Path, fmt: str, bev: torch.Tensor) -> tuple[np.ndarray, ...]:
    """Outputs ``(disp, cls, state)`` of an exported file on ``bev``, as numpy arrays."""
    if fmt == "torchscript":
        module = torch.jit.load(str(path), map_location="cpu")
        with torch.no_grad():
            return tuple(t.numpy() for t in module(bev))
    if fmt == "onnx":
        try:
            import onnxruntime as ort
        except ImportError as err:
            raise RuntimeError(
                "checking an ONNX export needs onnxruntime: pip install 'motionnet-pl[export]'"
            ) from err
        session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        return tuple(session.run(list(OUTPUT_NAMES), {"bev": bev.numpy()}))
    raise ValueError(f"format must be one of {FORMATS}, got {fmt!r}")


def check_export(
    path: str | Path, fmt: str, net: nn.Module, bev: torch.Tensor, atol: float = DEFAULT_ATOL
) -> dict[str, float]:
    """Max absolute difference per output between the exported file and eager ``net`` (fp32,
    eval mode) on ``bev``; raises ``RuntimeError`` naming the output when one exceeds ``atol``.
    """
    net = net.eval()
    with torch.no_grad():
        out = net(bev)
    eager = {"disp": out.disp, "cls": out.cls, "state": out.state}
    got = dict(zip(OUTPUT_NAMES, run_exported(path, fmt, bev), strict=True))
    diffs = {}
    for name in OUTPUT_NAMES:
        if tuple(got[name].shape) != tuple(eager[name].shape):
            raise RuntimeError(
                f"{path}: output {name!r} has shape {list(got[name].shape)}, eager gives "
                f"{list(eager[name].shape)}"
            )
        diffs[name] = float(np.abs(got[name] - eager[name].numpy()).max())
    bad = {k: v for k, v in diffs.items() if not v <= atol}
    if bad:
        raise RuntimeError(f"{path}: exported {fmt} differs from eager by more than {atol}: {bad}")
    return diffs


def export(
    net: nn.Module,
    out: str | Path,
    fmt: str,
    example: torch.Tensor,
    fold_bn: bool = True,
    atol: float = DEFAULT_ATOL,
) -> dict[str, float]:
    """Write ``net`` (folded unless ``fold_bn`` is False) as ``fmt`` to ``out`` and check it
    against eager ``net`` on ``example``; returns the max absolute difference per output."""
    if fmt not in FORMATS:
        raise ValueError(f"format must be one of {FORMATS}, got {fmt!r}")
    net = net.eval()
    prepared = fold_batchnorm(net) if fold_bn else net
    writer = export_torchscript if fmt == "torchscript" else export_onnx
    writer(prepared, out, example)
    return check_export(out, fmt, net, example, atol)


def load_network(ckpt: str | None) -> nn.Module:
    """The network ``ckpt`` was trained with, its weights loaded (``checkpoints.load_network``:
    any backbone of ours from the config the checkpoint carries, or the authors' files), or
    the release's architecture randomly initialised when ``ckpt`` is None."""
    from motionnet_pl.checkpoints.loader import load_network as load

    return load(ckpt).net


class GivenSide(int):
    """``--grid`` as the command line gave it (the default is a plain ``int``)."""


def export_shape(loaded: Any, grid: int | None) -> tuple[int, int, int, int]:
    """``(T, Z, H, W)`` of the example input: the grid the checkpoint carries (a ``grid`` the
    command line gives, ``GivenSide``, must then be its side in cells), else the network's
    frames and height bins on a ``grid`` x ``grid`` crop (None: the release's)."""
    from motionnet_pl.checkpoints.loader import CheckpointError

    if (loaded.config or {}).get("data"):
        shape = loaded.clip_settings().shape
        if isinstance(grid, GivenSide) and grid != shape[2]:
            raise CheckpointError(
                f"--grid {grid}: the checkpoint {loaded.source} was trained on a "
                f"{shape[2]} x {shape[3]} grid; leave --grid out to export at its grid"
            )
        return shape
    backbone = loaded.net.backbone
    size = DEFAULT_CLIP.grid.H if grid is None else grid
    return (backbone.num_frames, backbone.in_channels, size, size)


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog="motionnet-export", description=__doc__.split("\n\n")[0])
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--ckpt", help="checkpoint: the authors' .pth or our Lightning .ckpt")
    src.add_argument("--random-init", action="store_true", help="random weights (a smoke test)")
    p.add_argument("--format", choices=FORMATS, default="onnx")
    p.add_argument("--out", required=True, help="output file (.onnx or .pt)")
    p.add_argument(
        "--grid",
        type=GivenSide,
        default=DEFAULT_CLIP.grid.H,
        help="H = W of the example input, cells (a checkpoint's own grid when it carries one)",
    )
    p.add_argument("--no-fold-bn", action="store_true", help="export BatchNorm as it is")
    p.add_argument("--atol", type=float, default=DEFAULT_ATOL, help="check tolerance")
    return p


@friendly_errors
def main(argv: list[str] | None = None) -> int:
    from motionnet_pl.checkpoints.loader import load_network as load

    args = build_parser().parse_args(argv)
    loaded = load(None if args.random_init else args.ckpt)
    frames, bins, height, width = export_shape(loaded, args.grid)
    example = example_input(frames, bins, height, width=width)
    diffs = export(loaded.net, args.out, args.format, example, not args.no_fold_bn, args.atol)
    worst = ", ".join(f"{k} {v:.2e}" for k, v in diffs.items())
    print(f"wrote {args.out} ({args.format}); max |exported - eager|: {worst}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
