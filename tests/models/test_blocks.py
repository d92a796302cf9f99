"""Building blocks: the temporal conv as a 2D conv equals the Conv3d it replaces."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from motionnet_pl.models.blocks import TemporalConvBnReLU
from motionnet_pl.models.layout import bev_channels_last


def _reference(block: TemporalConvBnReLU, x: torch.Tensor) -> torch.Tensor:
    """The textbook form: Conv3d on [B, C, T, H, W], BatchNorm3d, ReLU, back to [B, T, C, H, W]."""
    y = F.relu(block.bn(block.conv(x.transpose(1, 2).contiguous())))
    return y.transpose(1, 2)


@pytest.mark.parametrize("channels_last", [False, True])
@pytest.mark.parametrize("kernel", [1, 2, 3])
def test_temporal_conv_equals_conv3d_with_gradients(kernel, channels_last):
    torch.manual_seed(kernel)
    block = TemporalConvBnReLU(6, kernel).train()
    x = torch.randn(2, 4, 6, 5, 7)
    if channels_last:
        x = bev_channels_last(x)  # memory (B, T, H, W, C), as the fast paths lay it out
    x1 = x.clone().requires_grad_(True)
    x2 = x.clone().requires_grad_(True)
    got = block(x1)
    assert got.shape == (2, 4 - kernel + 1, 6, 5, 7)
    want = _reference(block, x2)
    torch.testing.assert_close(got, want, atol=1e-5, rtol=1e-5)
    g = torch.randn_like(want)
    (grad_w,) = torch.autograd.grad((got * g).sum(), block.conv.weight, retain_graph=True)
    (grad_w_ref,) = torch.autograd.grad((want * g).sum(), block.conv.weight, retain_graph=True)
    torch.testing.assert_close(grad_w, grad_w_ref, atol=1e-4, rtol=1e-4)
    (got * g).sum().backward()
    (want * g).sum().backward()
    torch.testing.assert_close(x1.grad, x2.grad, atol=1e-5, rtol=1e-5)
    # Hand check of one output value: frame 0 mixes frames 0..k-1 of the same cell.
    block.eval()
    with torch.no_grad():
        y = block(x)
        w = block.conv.weight[:, :, :, 0, 0]  # [C_out, C_in, k]
        bn = block.bn
        pre = block.conv.bias[2] + sum(w[2, :, i] @ x[1, i, :, 3, 4] for i in range(kernel))
        scale = bn.weight[2] / torch.sqrt(bn.running_var[2] + bn.eps)
        val = torch.relu((pre - bn.running_mean[2]) * scale + bn.bias[2])
    assert y[1, 0, 2, 3, 4].item() == pytest.approx(val.item(), abs=1e-5)


def test_temporal_conv_refuses_too_few_frames():
    with pytest.raises(ValueError, match="at least that many frames"):
        TemporalConvBnReLU(4, 3)(torch.zeros(1, 2, 4, 3, 3))
