"""The deployment graph (motionnet_pl.deploy.graph): the network rewritten with its frames
unrolled and the motion weights cumulated computes the same function."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from motionnet_pl.deploy.fast import fold_batchnorm
from motionnet_pl.deploy.graph import DeploymentGraph, FrameTemporalConv, cumulated_motion
from motionnet_pl.models.backbones.stpn import STPN
from motionnet_pl.models.blocks import TemporalConvBnReLU
from motionnet_pl.models.heads import MotionNetHeads
from motionnet_pl.models.motionnet import MotionNet
from tests.helpers import random_bev, random_bn_model, randomise_batchnorm


def _small(fusion: str = "mid", block: str = "stc", **heads) -> nn.Module:
    torch.manual_seed(0)
    backbone = STPN(channels=(8, 16, 16, 32, 32), fusion=fusion, block=block)
    return randomise_batchnorm(MotionNet(backbone, MotionNetHeads(in_channels=8, **heads)))


def _assert_same(net: nn.Module, bev: torch.Tensor, rewrites: list[str]) -> None:
    graph = DeploymentGraph(net).eval()
    assert graph.rewrites == rewrites
    with torch.no_grad():
        want = net(bev.float())
        disp, cls, state = graph(bev)
    steps = want.disp.shape[1]
    torch.testing.assert_close(disp.unflatten(1, (steps, 2)), want.absolute_disp(),
                               atol=1e-5, rtol=1e-5)  # fmt: skip
    torch.testing.assert_close(cls, want.cls, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(state, want.state, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("fold", [False, True])
def test_release_network_unrolled_and_cumulated_equals_its_forward(fold):
    net = random_bn_model()
    net = fold_batchnorm(net) if fold else net
    # batch 2, uint8 occupancy (the streaming voxeliser's): cast inside the graph
    bev = random_bev(batch=2, size=32, seed=4)
    _assert_same(net, bev.to(torch.uint8), ["frames unrolled", "cumulated motion weights"])


@pytest.mark.parametrize(
    ("fusion", "block", "rewrites"),
    [
        ("late", "stc", ["frames unrolled", "cumulated motion weights"]),
        ("early", "stc", ["cumulated motion weights"]),  # early-fusion blocks: as it is
        ("mid", "c3d", ["cumulated motion weights"]),  # 3-D blocks: as it is
    ],
)
def test_other_backbones_keep_their_forward(fusion, block, rewrites):
    _assert_same(_small(fusion, block), random_bev(batch=1, size=32, seed=2), rewrites)


def test_absolute_heads_and_heads_without_state():
    _assert_same(_small(relative=False), random_bev(size=16, seed=5), ["frames unrolled"])
    _assert_same(
        _small(use_state=False),
        random_bev(size=16, seed=6),
        ["frames unrolled", "cumulated motion weights"],
    )


def test_cumulated_weights_by_hand():
    # Two steps, one hidden channel: offsets (1, 2) and (3, 4) per unit feature, biases (0.5, 0),
    # (0.25, 1): the absolute displacement at step 1 is the sum of both steps.
    heads = MotionNetHeads(in_channels=1, hidden_channels=1, future_steps=2)
    with torch.no_grad():
        heads.motion.out.weight.copy_(torch.tensor([1.0, 2.0, 3.0, 4.0]).view(4, 1, 1, 1))
        heads.motion.out.bias.copy_(torch.tensor([0.5, 0.0, 0.25, 1.0]))
    summed = cumulated_motion(heads)
    assert summed.relative is False and heads.relative is True  # a copy
    assert summed.motion.out.weight.flatten().tolist() == [1.0, 2.0, 4.0, 6.0]
    assert summed.motion.out.bias.tolist() == [0.5, 0.0, 0.75, 1.0]


def test_temporal_conv_as_channel_concatenation_by_hand():
    # Kernel 2 over one channel: out_t = 2 x_t + 3 x_{t+1} + 1 (BN of unit statistics, ReLU).
    temporal = TemporalConvBnReLU(1, 2).eval()
    with torch.no_grad():
        temporal.conv.weight.copy_(torch.tensor([2.0, 3.0]).view(1, 1, 2, 1, 1))
        temporal.conv.bias.fill_(1.0)
        temporal.bn.running_var.fill_(1.0 - temporal.bn.eps)
    frames = [torch.full((1, 1, 2, 2), float(v)) for v in (1.0, -2.0, 4.0)]
    with torch.no_grad():
        out = FrameTemporalConv(temporal)(frames)
    assert [float(t[0, 0, 0, 0]) for t in out] == [0.0, 9.0]  # relu(2 - 6 + 1), relu(-4 + 12 + 1)
    stacked = torch.stack(frames, dim=1)  # [B, T, C, H, W]
    with torch.no_grad():
        want = temporal(stacked)
    torch.testing.assert_close(torch.stack(out, dim=1), want)
