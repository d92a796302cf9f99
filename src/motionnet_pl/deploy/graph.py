"""The network rewritten for graph compilers that run it outside PyTorch (OpenVINO): the same
function in operations those compilers keep in their native 4-D channels-last layout.

``deployment_graph(net)``: ``bev [B, T, Z, H, W] -> (disp [B, 2 S, H, W], cls, state)`` with
``disp`` the absolute displacement to each future step (step-major, channel ``2 s + c``),
equal to ``net(bev).absolute_disp()`` up to float rounding. Two rewrites, each exact in real
arithmetic:

- **Frames unrolled** (an ``STPN`` with STC levels and no early-fusion blocks, the paper's
  network): every frame is its own ``[B, C, H, W]`` map through the stem and the encoder's 2-D
  convolutions; the temporal max is an element-wise maximum of the frames, and a temporal
  convolution of kernel ``(k, 1, 1)`` is a 1 x 1 convolution of ``k`` frames concatenated
  along channels (weights ``W'[o, j C + c] = W[o, c, j]``). No 5-D tensor is formed, so the
  compiler inserts no layout conversions around the frames (the batched ``[B T, C, H, W]`` view
  and its ``[B, T, C, H, W]`` reshape each cost one). Other backbones run as they are.
- **Cumulated motion weights** (``MotionNetHeads`` with relative offsets): the absolute
  displacement at step ``s`` is the sum of the offsets of steps ``0..s``, a linear function of
  the head's hidden features, so the motion head's last 1 x 1 convolution with weights and bias
  summed over the steps gives it directly: no cumulative sum after the network.
"""

from __future__ import annotations

import copy

import torch
import torch.nn.functional as F
from torch import nn

from motionnet_pl.models.backbones.stpn import STPN
from motionnet_pl.models.blocks import EncoderLevel, TemporalConvBnReLU
from motionnet_pl.models.heads import MotionNetHeads


def _maximum(frames: list[torch.Tensor]) -> torch.Tensor:
    out = frames[0]
    for frame in frames[1:]:
        out = torch.maximum(out, frame)
    return out


class FrameTemporalConv(nn.Module):
    """A ``TemporalConvBnReLU`` (eval mode) on a list of per-frame maps ``[B, C, H, W]``: output
    frame ``t`` is ``relu(bn(conv1x1(cat(frames[t : t + k], channels))))``."""

    def __init__(self, temporal: TemporalConvBnReLU):
        super().__init__()
        weight = temporal.conv.weight.detach()  # [O, C, k, 1, 1]
        out_channels, channels, kernel = weight.shape[:3]
        self.kernel = kernel
        self.conv = nn.Conv2d(
            kernel * channels, out_channels, 1, bias=temporal.conv.bias is not None
        )
        with torch.no_grad():
            flat = weight[:, :, :, 0, 0].permute(0, 2, 1).reshape(out_channels, kernel * channels)
            self.conv.weight.copy_(flat[:, :, None, None])
            if temporal.conv.bias is not None:
                self.conv.bias.copy_(temporal.conv.bias.detach())
        self.bn: nn.Module = nn.Identity()
        if isinstance(temporal.bn, nn.BatchNorm3d):  # not folded: the same statistics in 2-D
            bn = nn.BatchNorm2d(out_channels, eps=temporal.bn.eps)
            bn.load_state_dict(temporal.bn.state_dict())
            self.bn = bn.eval()

    def forward(self, frames: list[torch.Tensor]) -> list[torch.Tensor]:
        k = self.kernel
        return [
            F.relu(self.bn(self.conv(torch.cat(frames[t : t + k], dim=1))))
            for t in range(len(frames) - k + 1)
        ]


def unrollable(backbone: nn.Module) -> bool:
    """Whether ``FrameUnrolledSTPN`` can rewrite ``backbone``: an ``STPN`` without early-fusion
    blocks whose encoder levels are 2-D convolutions with an optional ``TemporalConvBnReLU``."""
    return (
        type(backbone) is STPN
        and not backbone.early
        and all(
            type(level) is EncoderLevel
            and (level.temporal is None or type(level.temporal) is TemporalConvBnReLU)
            for level in backbone.encoder
        )
    )


class FrameUnrolledSTPN(nn.Module):
    """``STPN.forward`` (eval mode) with the frames unrolled (module docstring); shares the
    STPN's stem, encoder convolutions and decoder. ``bev [B, T, Z, H, W] -> [B, C0, H, W]``."""

    def __init__(self, stpn: STPN):
        super().__init__()
        if not unrollable(stpn):
            raise TypeError("FrameUnrolledSTPN: an STPN of STC levels without early blocks")
        self.num_frames = stpn.num_frames
        self.stem = stpn.stem
        self.levels = nn.ModuleList(level.convs for level in stpn.encoder)
        self.temporal = nn.ModuleList(
            FrameTemporalConv(level.temporal) if level.temporal is not None else nn.Identity()
            for level in stpn.encoder
        )
        self.has_temporal = [level.temporal is not None for level in stpn.encoder]
        self.decoder = stpn.decoder

    def forward(self, bev: torch.Tensor) -> torch.Tensor:
        frames = [self.stem(bev[:, t]) for t in range(self.num_frames)]
        laterals = [_maximum(frames)]
        for convs, temporal, has_temporal in zip(
            self.levels, self.temporal, self.has_temporal, strict=True
        ):
            frames = [convs(frame) for frame in frames]
            if has_temporal:
                frames = temporal(frames)
            laterals.append(_maximum(frames))
        y = laterals[-1]
        for level, lateral in zip(self.decoder, reversed(laterals[:-1]), strict=True):
            y = level(y, lateral)
        return y


def cumulated_motion(heads: MotionNetHeads) -> MotionNetHeads:
    """A copy of ``heads`` whose motion channels are the absolute displacement (``relative``
    False): the last motion convolution's weights and bias summed over steps ``0..s`` for step
    ``s`` (in float64, then cast back). Heads that already regress absolute motion: a copy."""
    heads = copy.deepcopy(heads)
    if heads.relative:
        out = heads.motion.out
        steps = heads.future_steps
        weight = out.weight.detach().double().unflatten(0, (steps, 2)).cumsum(0).flatten(0, 1)
        summed = nn.Conv2d(out.in_channels, out.out_channels, 1, bias=out.bias is not None)
        with torch.no_grad():
            summed.weight.copy_(weight.to(out.weight.dtype))
            if out.bias is not None:
                bias = out.bias.detach().double().unflatten(0, (steps, 2)).cumsum(0).flatten()
                summed.bias.copy_(bias.to(out.bias.dtype))
        heads.motion.out = summed.to(out.weight.device)
        heads.relative = False
    return heads


class DeploymentGraph(nn.Module):
    """``bev [B, T, Z, H, W]`` (any dtype; cast to float) ``-> (disp [B, 2 S, H, W] absolute,
    cls [B, C, H, W], state [B, 2, H, W])``: ``net`` with the rewrites of the module docstring
    that apply to it. ``rewrites`` names them (for reports and tests)."""

    def __init__(self, net: nn.Module):
        super().__init__()
        self.rewrites: list[str] = []
        backbone, heads = getattr(net, "backbone", None), getattr(net, "heads", None)
        self.net: nn.Module | None = None
        if backbone is None or type(heads) is not MotionNetHeads:
            self.net = net  # any other network: its own forward, then the cumulative sum
            return
        if unrollable(backbone):
            backbone = FrameUnrolledSTPN(backbone)
            self.rewrites.append("frames unrolled")
        if heads.relative:
            self.rewrites.append("cumulated motion weights")
        self.backbone, self.heads = backbone, cumulated_motion(heads)

    def forward(self, bev: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        bev = bev.float()
        out = self.net(bev) if self.net is not None else self.heads(self.backbone(bev))
        return out.absolute_disp().flatten(1, 2), out.cls, out.state
