"""Building blocks: the temporal conv as a 2D conv equals the Conv3d it replaces; the training
forms of ReLU and the upsampling under torch.compile have the eager values and gradients."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from motionnet_pl.models import blocks
from motionnet_pl.models.blocks import DecoderLevel, TemporalConvBnReLU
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


def _compiled(fn, graphs: list):
    """``fn`` under ``torch.compile`` with a backend that keeps dynamo's graph and runs it eagerly
    (the blocks' training forms are chosen while dynamo traces)."""

    def backend(gm, example_inputs):
        graphs.append(gm)
        return gm.forward

    torch._dynamo.reset()
    return torch.compile(fn, backend=backend, dynamic=False)


def test_relu_under_compile_has_relus_gradient_without_a_mask():
    graphs: list = []
    x = torch.tensor([[-1.0, 0.0, 2.0, -0.0, 3.5]], requires_grad=True)
    weight = torch.tensor([[1.0, 2.0, 3.0, 4.0, 5.0]])
    out = _compiled(lambda t: blocks.relu(t) * weight, graphs)(x)
    assert torch.equal(out.detach(), torch.tensor([[0.0, 0.0, 6.0, 0.0, 17.5]]))
    out.sum().backward()
    # d/dx relu: 1 where x > 0, 0 elsewhere (x = 0 included, as F.relu's backward).
    assert torch.equal(x.grad, torch.tensor([[0.0, 0.0, 3.0, 0.0, 5.0]]))
    assert "autograd_function_apply" in graphs[0].code  # the mask-free form was traced
    # No backward pass to trace: F.relu itself.
    graphs.clear()
    with torch.no_grad():
        _compiled(blocks.relu, graphs)(x)
    assert "autograd_function_apply" not in graphs[0].code


def test_upsample2x_under_compile_sums_each_block_of_the_gradient():
    graphs: list = []
    x = torch.tensor([[[[1.0, 2.0], [3.0, 4.0]]]], requires_grad=True)
    g = torch.arange(16.0).view(1, 1, 4, 4)
    up = _compiled(blocks.upsample2x, graphs)(x)
    assert torch.equal(up.detach(), F.interpolate(x.detach(), scale_factor=2.0, mode="nearest"))
    (up * g).sum().backward()
    # Input (i, j) feeds output rows 2i..2i+1, columns 2j..2j+1.
    assert torch.equal(x.grad, torch.tensor([[[[0 + 1 + 4 + 5, 2 + 3 + 6 + 7],
                                               [8 + 9 + 12 + 13, 10 + 11 + 14 + 15]]]],
                                            dtype=torch.float32))  # fmt: skip
    assert "expand" in graphs[0].code and "interpolate" not in graphs[0].code


@pytest.mark.parametrize("channels_last", [False, True])
def test_decoder_level_under_compile_equals_eager_with_gradients(channels_last):
    torch.manual_seed(0)
    level = DecoderLevel(6, 4, 4).train()
    deep = torch.randn(2, 6, 3, 4)
    lateral = torch.randn(2, 4, 6, 8)
    if channels_last:
        level = level.to(memory_format=torch.channels_last)
        deep = deep.contiguous(memory_format=torch.channels_last)
        lateral = lateral.contiguous(memory_format=torch.channels_last)
    results = []
    for run in (level, _compiled(level, [])):
        d = deep.clone().requires_grad_(True)
        lat = lateral.clone().requires_grad_(True)
        y = run(d, lat)
        (y * torch.linspace(-1, 1, y.numel()).view_as(y)).sum().backward()
        results.append((y.detach(), d.grad, lat.grad, level.convs[0].conv.weight.grad.clone()))
        level.zero_grad(set_to_none=True)
    for got, want in zip(results[1], results[0], strict=True):
        torch.testing.assert_close(got, want, atol=1e-5, rtol=1e-5)
