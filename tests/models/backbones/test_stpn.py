"""STPN backbone, blocks, heads, the assembled MotionNet and the Static Model."""

from __future__ import annotations

import time

import pytest
import torch

from motionnet_pl.models.backbones.stpn import STPN
from motionnet_pl.models.blocks import TemporalConvBnReLU, temporal_max_pool
from motionnet_pl.models.heads import MotionNetHeads
from motionnet_pl.models.motionnet import MotionNet
from motionnet_pl.models.static import StaticModel


def _default_net() -> MotionNet:
    return MotionNet(STPN(), MotionNetHeads())


def test_parameter_count_matches_spec():
    assert sum(p.numel() for p in _default_net().parameters()) == 7_946_895


def test_output_shapes_small_grid():
    torch.manual_seed(0)
    net = _default_net()
    bev = torch.rand(2, 5, 13, 32, 32)
    assert net.backbone(bev).shape == (2, 32, 32, 32)
    out = net(bev)
    assert out.disp.shape == (2, 20, 2, 32, 32)
    assert out.cls.shape == (2, 5, 32, 32)
    assert out.state.shape == (2, 2, 32, 32)
    assert out.absolute_disp().shape == (2, 20, 2, 32, 32)


def test_temporal_schedule_5_3_1():
    stpn = STPN()
    assert stpn.temporal_sizes == (5, 3, 1, 1, 1)
    assert stpn.out_channels == 32
    seen = []
    for level in stpn.encoder:
        level.register_forward_hook(lambda _m, _i, out: seen.append(tuple(out.shape)))
    stpn(torch.rand(1, 5, 13, 32, 32))
    # [B, T, C, H, W] after each encoder level: T 5 -> 3 -> 1, H halves each time.
    assert seen == [(1, 3, 64, 16, 16), (1, 1, 128, 8, 8), (1, 1, 256, 4, 4), (1, 1, 512, 2, 2)]


def test_late_fusion_schedule_is_a_config_change():
    stpn = STPN(temporal_kernels=(0, 0, 3, 3))
    assert stpn.temporal_sizes == (5, 5, 5, 3, 1)
    assert stpn(torch.rand(1, 5, 13, 32, 32)).shape == (1, 32, 32, 32)


def test_bad_schedule_and_bad_input_are_refused():
    with pytest.raises(ValueError, match=r"temporal_kernels\[2\] = 3"):
        STPN(temporal_kernels=(3, 3, 3, 0))
    with pytest.raises(ValueError, match="one entry per encoder level"):
        STPN(temporal_kernels=(3, 3))
    with pytest.raises(ValueError, match=r"got \[1, 4, 13, 32, 32\]"):
        STPN()(torch.rand(1, 4, 13, 32, 32))
    with pytest.raises(ValueError, match="divisible by 16"):
        STPN()(torch.rand(1, 5, 13, 24, 24))
    with pytest.raises(ValueError, match="heads take 64 channels"):
        MotionNet(STPN(), MotionNetHeads(in_channels=64))


def test_temporal_conv_mixes_consecutive_frames_oldest_first():
    block = TemporalConvBnReLU(channels=1, kernel_size=3).eval()
    with torch.no_grad():
        block.conv.weight.copy_(torch.tensor([1.0, 10.0, 100.0]).view(1, 1, 3, 1, 1))
        block.conv.bias.zero_()
    # Frame t holds the value t + 1 in every cell: [B=1, T=5, C=1, H=2, W=2].
    x = torch.arange(1.0, 6.0).view(1, 5, 1, 1, 1).expand(1, 5, 1, 2, 2)
    y = block(x)
    assert y.shape == (1, 3, 1, 2, 2)
    # 1*1 + 10*2 + 100*3, then 2 + 30 + 400, then 3 + 40 + 500; BN eval divides by sqrt(1 + eps).
    expected = torch.tensor([321.0, 432.0, 543.0]) / (1 + 1e-5) ** 0.5
    assert torch.allclose(y[0, :, 0, 0, 0], expected)


def test_temporal_max_pool():
    x = torch.tensor([1.0, -2.0, 7.0, 3.0]).view(1, 4, 1, 1, 1)
    assert temporal_max_pool(x).shape == (1, 1, 1, 1)
    assert temporal_max_pool(x).item() == 7.0


def test_motion_channels_are_step_major():
    heads = MotionNetHeads().eval()
    with torch.no_grad():
        heads.motion.out.weight.zero_()
        heads.motion.out.bias.copy_(torch.arange(40.0))
    disp = heads(torch.rand(1, 32, 4, 4)).disp
    # Channel 2 * s + c is step s, coordinate c.
    assert disp[0, 7, 0, 2, 3].item() == 14.0
    assert disp[0, 7, 1, 0, 0].item() == 15.0
    assert disp[0, 19, 1, 1, 1].item() == 39.0


def test_heads_without_state_predict_moving():
    heads = MotionNetHeads(use_state=False)
    out = heads(torch.rand(2, 32, 4, 4))
    assert heads.state is None
    assert out.state.shape == (2, 2, 4, 4)
    assert bool((out.state.argmax(dim=1) == 1).all())


def test_static_model_predicts_nothing_moves():
    model = StaticModel()
    out = model(torch.rand(2, 5, 13, 8, 6))
    assert out.disp.shape == (2, 20, 2, 8, 6)
    assert bool((out.disp == 0).all())
    assert out.cls.shape == (2, 5, 8, 6) and out.state.shape == (2, 2, 8, 6)
    assert bool((out.cls.argmax(dim=1) == 0).all())
    assert bool((out.state.argmax(dim=1) == 0).all())
    # Stands in for a network under an optimizer: one parameter, backward works.
    assert len(list(model.parameters())) == 1
    (out.disp.sum() + out.cls.sum()).backward()
    assert model.dummy.grad is not None and model.dummy.grad.item() == 0.0


@pytest.mark.slow
def test_full_resolution_cpu_latency():
    net = _default_net().eval()
    bev = torch.rand(1, 5, 13, 256, 256)
    with torch.inference_mode():
        net(bev)  # warm-up
        start = time.perf_counter()
        out = net(bev)
        elapsed = time.perf_counter() - start
    assert out.disp.shape == (1, 20, 2, 256, 256)
    assert elapsed > 0  # the figure itself is the bench's (make bench)


def _random_bn_stats(net: torch.nn.Module) -> torch.nn.Module:
    gen = torch.Generator().manual_seed(3)
    for m in net.modules():
        if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
            m.running_mean.copy_(torch.randn(m.num_features, generator=gen))
            m.running_var.copy_(torch.rand(m.num_features, generator=gen) + 0.5)
            m.weight.data.copy_(torch.randn(m.num_features, generator=gen))
    return net


@pytest.mark.parametrize("kwargs", [{}, {"fusion": "late"}, {"num_frames": 3}])
def test_frame_by_frame_equals_the_batched_order_in_eval(kwargs):
    torch.manual_seed(0)
    stpn = _random_bn_stats(STPN(**kwargs)).double().eval()
    stems = []
    stpn.stem.register_forward_hook(lambda _m, inp, _out: stems.append(tuple(inp[0].shape)))
    bev = (torch.rand(2, stpn.num_frames, 13, 32, 32, dtype=torch.float64) < 0.3).double()
    with torch.no_grad():
        want = stpn(bev)
        assert stems == [(2 * stpn.num_frames, 13, 32, 32)] and not stpn.runs_frame_by_frame
        stpn.frame_by_frame = True
        got = stpn(bev)
    assert stpn.runs_frame_by_frame
    # One stem call per frame, each with the whole batch; the values are the batched ones.
    assert stems[1:] == [(2, 13, 32, 32)] * stpn.num_frames
    torch.testing.assert_close(got, want, rtol=0, atol=1e-12)


def test_frame_by_frame_is_ignored_in_training_and_early_fusion():
    torch.manual_seed(0)
    bev = torch.rand(2, 5, 13, 16, 16)
    stpn = STPN()
    stpn.frame_by_frame = True
    # Training mode: BatchNorm takes statistics over all B * T frames, so the order stays.
    assert stpn.train().runs_frame_by_frame is False
    early = STPN(fusion="early")
    early.frame_by_frame = True
    assert early.eval().runs_frame_by_frame is False
    stpn.eval()
    assert stpn.runs_frame_by_frame
    with torch.no_grad():
        batched = STPN()
        batched.load_state_dict(stpn.state_dict())
        torch.testing.assert_close(stpn(bev), batched.eval()(bev), rtol=0, atol=1e-5)
