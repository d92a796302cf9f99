"""MotionNetOutput helpers: the cumulative sum over steps equals torch.cumsum bit for bit."""

from __future__ import annotations

import pytest
import torch

from motionnet_pl.models.output import MotionNetOutput, cumsum_steps


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16, torch.float64])
@pytest.mark.parametrize("layout", ["contiguous", "channels_last", "sliced"])
def test_cumsum_steps_equals_torch_cumsum_bit_for_bit(dtype, layout):
    torch.manual_seed(0)
    base = (torch.randn(2, 21, 2, 5, 6) * 10).to(dtype)
    if layout == "channels_last":  # as a channels-last head gives it: a view of [B, 2S, H, W]
        flat = base.flatten(1, 2).contiguous(memory_format=torch.channels_last)
        base = flat.unflatten(1, (21, 2))
    grad = torch.randn(2, 20, 2, 5, 6).to(dtype)
    results = []
    for fn in (lambda t: torch.cumsum(t, dim=1), cumsum_steps):
        x = base.clone().requires_grad_(True)
        y = fn(x[:, 1:] if layout == "sliced" else x[:, :20])
        y.backward(grad)
        results.append((y.detach(), x.grad))
    (want, want_grad), (got, got_grad) = results
    assert got.dtype == dtype
    assert torch.equal(got, want)
    assert torch.equal(got_grad, want_grad)


def test_cumsum_steps_by_hand():
    rel = torch.tensor([[[1.0], [2.0], [-0.5]]])  # [B=1, S=3, 1]
    x = rel.clone().requires_grad_(True)
    out = cumsum_steps(x)
    assert out.tolist() == [[[1.0], [3.0], [2.5]]]
    # d(sum_s w_s * out_s) / d rel_k = sum_{s >= k} w_s
    (out[:, :, 0] * torch.tensor([1.0, 10.0, 100.0])).sum().backward()
    assert x.grad.tolist() == [[[111.0], [110.0], [100.0]]]
    disp = MotionNetOutput(rel, torch.zeros(1, 5, 1), torch.zeros(1, 2, 1)).absolute_disp()
    assert disp.tolist() == [[[1.0], [3.0], [2.5]]]
