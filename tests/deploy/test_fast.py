"""BatchNorm folding and the fast inference path (motionnet_pl.inference)."""

from __future__ import annotations

import math
import warnings

import pytest
import torch
from torch import nn

from motionnet_pl.deploy.fast import (
    compile_for_inference,
    count_batchnorm,
    fold_batchnorm,
    fold_conv_bn,
)
from motionnet_pl.evaluation.metrics import MotionNetMetrics
from motionnet_pl.models.blocks import ConvBnReLU2d
from motionnet_pl.models.output import MotionNetOutput
from motionnet_pl.models.postprocess import suppress_jitter
from motionnet_pl.utils import hardware
from tests.helpers import random_bev, random_bn_model, randomise_batchnorm

# bf16 tolerance on every output: 2 % of the largest eager magnitude of that output.
BF16_REL_TOL = 0.02


def test_fold_conv_bn_hand_computed():
    conv = nn.Conv2d(1, 1, 1)
    bn = nn.BatchNorm2d(1, eps=1.0).eval()
    with torch.no_grad():
        conv.weight.fill_(2.0)
        conv.bias.fill_(1.0)
        bn.running_mean.fill_(1.0)
        bn.running_var.fill_(3.0)  # sqrt(3 + eps) = 2
        bn.weight.fill_(4.0)  # scale = 4 / 2 = 2
        bn.bias.fill_(0.5)
    fused = fold_conv_bn(conv, bn)
    # w' = 2 * 2 = 4, b' = (1 - 1) * 2 + 0.5 = 0.5
    assert fused.weight.item() == pytest.approx(4.0)
    assert fused.bias.item() == pytest.approx(0.5)
    x = torch.full((1, 1, 1, 1), 3.0)
    # bn(conv(3)) = (7 - 1) / 2 * 4 + 0.5 = 12.5
    assert fused(x).item() == pytest.approx(12.5)
    assert bn(conv(x)).item() == pytest.approx(12.5)


def test_fold_conv3d_without_bias():
    conv = nn.Conv3d(2, 3, (3, 1, 1), bias=False)
    bn = nn.BatchNorm3d(3).eval()
    with torch.no_grad():
        bn.running_mean.copy_(torch.tensor([0.5, -1.0, 2.0]))
        bn.running_var.copy_(torch.tensor([4.0, 1.0, 0.25]))
    fused = fold_conv_bn(conv, bn)
    x = torch.randn(1, 2, 5, 4, 4)
    torch.testing.assert_close(fused(x), bn(conv(x)), atol=1e-5, rtol=0)


def test_fold_rejects_mismatched_pair():
    with pytest.raises(TypeError, match="Conv2d \\+ BatchNorm2d"):
        fold_conv_bn(nn.Conv2d(1, 2, 1), nn.BatchNorm3d(2))
    with pytest.raises(ValueError, match="3 features"):
        fold_conv_bn(nn.Conv2d(1, 2, 1), nn.BatchNorm2d(3))


def test_fold_batchnorm_network_equal_and_original_untouched():
    model = random_bn_model()
    before = {k: v.clone() for k, v in model.state_dict().items()}
    folded = fold_batchnorm(model)
    # 2 stem + 4 x 2 encoder + 2 temporal + 4 x 2 decoder + 3 heads = 23 BatchNorms
    assert count_batchnorm(model) == 23
    assert count_batchnorm(folded) == 0
    bev = random_bev(batch=2, seed=1)
    with torch.no_grad():
        want, got = model(bev), folded(bev)
    for name in ("disp", "cls", "state"):
        torch.testing.assert_close(getattr(got, name), getattr(want, name), atol=1e-5, rtol=0)
    for k, v in model.state_dict().items():
        assert torch.equal(v, before[k]), k


def test_fp32_fast_path_matches_eager():
    model = random_bn_model()
    bev = random_bev(seed=1)
    with torch.no_grad():
        want = model(bev)
    fast = compile_for_inference(model, precision="fp32", compile=False)
    got = fast(bev)
    assert got.disp.dtype == torch.float32 and got.disp.shape == (1, 20, 2, 32, 32)
    assert (got.disp - want.disp).abs().max().item() <= 1e-4
    for name in ("cls", "state"):
        assert (getattr(got, name) - getattr(want, name)).abs().max().item() <= 1e-4


def test_compile_for_inference_sets_frame_by_frame_on_the_copy_only():
    model = random_bn_model()
    plain = compile_for_inference(model, precision="fp32", compile=False)
    assert not plain.settings.frame_by_frame and not plain.module.backbone.frame_by_frame
    fast = compile_for_inference(model, precision="fp32", compile=False, frame_by_frame=True)
    assert fast.settings.frame_by_frame and fast.module.backbone.runs_frame_by_frame
    assert model.backbone.frame_by_frame is False  # the caller's model is left as it was
    bev = random_bev(batch=2, seed=1)
    torch.testing.assert_close(fast(bev).disp, plain(bev).disp, rtol=0, atol=1e-6)


@pytest.mark.filterwarnings("ignore::motionnet_pl.utils.hardware.SlowPrecisionWarning")
def test_bf16_fast_path_within_tolerance_and_metrics():
    model = random_bn_model()
    bev = random_bev(batch=2, seed=1)
    with torch.no_grad():
        want = model(bev)
    got = compile_for_inference(model, precision="bf16", compile=False)(bev)
    for name in ("disp", "cls", "state"):
        w, g = getattr(want, name), getattr(got, name)
        assert g.dtype == torch.float32
        assert (g - w).abs().max().item() <= BF16_REL_TOL * w.abs().max().item(), name
    agree = (got.cls.argmax(1) == want.cls.argmax(1)).float().mean().item()
    assert agree >= 0.99

    # Metrics on a synthetic target: the eager prediction scaled up so motion survives jitter
    # suppression, plus a fixed perturbation; bf16 must change them by <= 1 % relative.
    gen = torch.Generator().manual_seed(3)
    b, _, h, w = want.cls.shape
    target = torch.randn(b, 20, 2, h, w, generator=gen).cumsum(1) * 0.3
    labels = torch.randint(0, 5, (b, h, w), generator=gen)
    cat = nn.functional.one_hot(labels, 5).permute(0, 3, 1, 2).float()
    valid = torch.ones(b, 20, h, w, dtype=torch.bool)
    non_empty = torch.ones(b, h, w, dtype=torch.bool)

    def results(out):
        metric = MotionNetMetrics(border=2)
        disp = suppress_jitter(out.absolute_disp() * 20.0, out.cls, None, use_class=False)
        metric.update(disp, out.cls, target, valid, cat, non_empty)
        return {k: float(v) for k, v in metric.compute().items()}

    r_eager, r_bf16 = results(want), results(got)
    for key, value in r_eager.items():
        if math.isfinite(value) and value != 0:
            assert abs(r_bf16[key] - value) <= 0.01 * abs(value), (key, value, r_bf16[key])


def test_auto_precision_is_bf16_only_where_it_is_native(monkeypatch):
    model = random_bn_model()
    monkeypatch.setattr(hardware, "native_bf16", lambda device="cpu": False)
    assert compile_for_inference(model, precision="auto", compile=False).settings.precision == (
        "fp32"
    )
    # Asked for by name on such a CPU, bf16 runs, with one line saying it is emulated.
    monkeypatch.setattr(hardware, "cpu_name", lambda: "Test CPU 9000")
    with pytest.warns(hardware.SlowPrecisionWarning, match=r"precision=bf16 .*Test CPU 9000.*"
                      r"no AVX512-BF16 or AMX.*precision=\"auto\" \(fp32 here\)"):  # fmt: skip
        assert compile_for_inference(model, precision="bf16", compile=False).settings.precision == (
            "bf16"
        )
    monkeypatch.setattr(hardware, "native_bf16", lambda device="cpu": True)
    with warnings.catch_warnings():
        warnings.simplefilter("error", hardware.SlowPrecisionWarning)
        fast = compile_for_inference(model, precision="auto", compile=False)
        assert compile_for_inference(model, precision="bf16", compile=False).settings.precision == (
            "bf16"
        )
    assert fast.settings.precision == "bf16"
    bev = random_bev(batch=1, seed=1)
    with torch.no_grad():
        want = model(bev)
    got = fast(bev)  # autocast to bf16 then: not the fp32 result, within bf16's tolerance
    assert not torch.equal(got.cls, want.cls)
    assert (got.cls - want.cls).abs().max() <= BF16_REL_TOL * want.cls.abs().max()


def test_compile_for_inference_rejects_bad_precision():
    with pytest.raises(ValueError, match="precision"):
        compile_for_inference(nn.Conv2d(1, 1, 1), precision="fp16")


@pytest.mark.slow
def test_compiled_fast_path_matches_eager():
    model = random_bn_model()
    bev = random_bev(seed=1)
    with torch.no_grad():
        want = model(bev)
    got = compile_for_inference(model, precision="fp32", compile=True)(bev)
    assert (got.disp - want.disp).abs().max().item() <= 1e-4
    got16 = compile_for_inference(model, precision="bf16", compile=True)(bev)
    assert (got16.disp - want.disp).abs().max().item() <= BF16_REL_TOL * want.disp.abs().max()


def test_postprocessed_equals_eager_suppression_and_argmax():
    model = random_bn_model()
    bev = random_bev(batch=2, seed=1)
    with torch.no_grad():
        out = model(bev)
    for pp in ({"use_class": True, "use_state": True, "min_norm": 0.2}, {"use_class": False}):
        want = suppress_jitter(out.absolute_disp(), out.cls, out.state, **pp)
        fast = compile_for_inference(model, precision="fp32", compile=False)
        disp, cls, state = fast.postprocessed(**pp)(bev)
        assert disp.shape == (2, 20, 2, 32, 32) and disp.dtype == torch.float32
        assert (disp - want).abs().max().item() <= 1e-4
        assert torch.equal(cls, out.cls.argmax(1)) and torch.equal(state, out.state.argmax(1))


def test_fast_path_takes_uint8_channels_last_occupancy():
    model = random_bn_model()
    bev = random_bev(seed=1)
    fast = compile_for_inference(model, precision="fp32", compile=False)
    occ = (bev > 0).to(torch.uint8).permute(0, 1, 3, 4, 2).contiguous().permute(0, 1, 4, 2, 3)
    a, b = fast(bev), fast(occ)
    for name in ("disp", "cls", "state"):
        assert torch.equal(getattr(a, name), getattr(b, name)), name
        assert getattr(a, name).is_contiguous()


class _TinyNet(nn.Module):
    """A small network with the MotionNet interface: frames stacked into channels, one
    ConvBnReLU2d, 1x1 heads."""

    def __init__(self, frames: int = 2, z: int = 3, steps: int = 2):
        super().__init__()
        self.body = ConvBnReLU2d(frames * z, 8)
        self.motion = nn.Conv2d(8, 2 * steps, 1)
        self.cls = nn.Conv2d(8, 5, 1)
        self.state = nn.Conv2d(8, 2, 1)
        self.steps = steps

    def forward(self, bev):
        feat = self.body(bev.flatten(1, 2))
        disp = self.motion(feat).unflatten(1, (self.steps, 2))
        return MotionNetOutput(disp=disp, cls=self.cls(feat), state=self.state(feat))


@pytest.mark.slow  # inductor compiles the full network
def test_compiled_path_freezes_weights_into_fused_onednn_convs():
    """With inductor on a CPU the weights are frozen: the BatchNorm-folded conv runs as one
    oneDNN conv with its ReLU fused (``mkldnn::_convolution_pointwise``), and outputs stay
    within 1e-4 of eager fp32."""
    if not torch.backends.mkldnn.is_available():
        pytest.skip("oneDNN not available")
    torch.manual_seed(0)
    net = _TinyNet().eval()
    with torch.no_grad():
        net.body.bn.running_mean.uniform_(-0.2, 0.2)
        net.body.bn.running_var.uniform_(0.5, 2.0)
    bev = random_bev(1, 2, 3, 16, density=0.2)
    with torch.no_grad():
        want = net(bev)
    fast = compile_for_inference(net, precision="fp32")
    got = fast(bev)
    assert (got.disp - want.disp).abs().max().item() <= 1e-4
    with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]) as prof:
        fast(bev)
    names = {e.name for e in prof.events()}
    assert any("_convolution_pointwise" in n for n in names), sorted(names)


# ----------------------------------------------------------------- every backbone of conf/model
from tests.checkpoints.test_backbone_checkpoints import (  # noqa: E402
    CHOICES,
    SMALL,
    backbone_config,
    example_backbone,  # noqa: F401 - the fixture
)


def _backbone_network(choice: str) -> nn.Module:
    """``choice``'s network (32 x 32 grid) with random BatchNorm statistics and affines."""
    from motionnet_pl.builders import build_module

    torch.manual_seed(0)
    return randomise_batchnorm(build_module(backbone_config(choice, *SMALL)).net)


def _assert_outputs_close(got: MotionNetOutput, want: MotionNetOutput, atol: float = 1e-4):
    for field in ("disp", "cls", "state"):
        assert (getattr(got, field) - getattr(want, field)).abs().max().item() <= atol, field


@pytest.mark.usefixtures("example_backbone")
@pytest.mark.parametrize("choice", CHOICES)
def test_every_backbone_is_folded_and_runs_as_eager(choice):
    from motionnet_pl.models.postprocess import JitterSettings

    net = _backbone_network(choice)
    bev = random_bev(density=0.1)
    with torch.no_grad():
        want = net(bev)
    fast = compile_for_inference(net, compile=False)  # folded, channels-last
    assert count_batchnorm(fast.module) == 0 and count_batchnorm(net) > 0
    _assert_outputs_close(fast(bev), want)
    disp, cls, _ = fast.postprocessed(JitterSettings())(bev)
    expected = suppress_jitter(want.absolute_disp(), want.cls, want.state)
    assert (disp - expected).abs().max().item() <= 1e-3 and torch.equal(cls, want.cls.argmax(1))


@pytest.mark.slow  # one compile per backbone
@pytest.mark.usefixtures("example_backbone")
@pytest.mark.parametrize("choice", CHOICES)
def test_every_backbone_compiles_and_runs_as_eager(choice):
    net = _backbone_network(choice)
    bev = random_bev(density=0.1)
    with torch.no_grad():
        want = net(bev)
    _assert_outputs_close(compile_for_inference(net, compile=True)(bev), want)


def test_what_cannot_be_folded_is_left_as_it_is():
    torch.manual_seed(0)
    net = nn.Sequential(
        nn.Conv2d(2, 3, 1), nn.BatchNorm2d(3), nn.ReLU(), nn.BatchNorm2d(3), nn.Conv2d(3, 3, 1)
    )
    for m in net.modules():
        if isinstance(m, nn.BatchNorm2d):
            m.running_mean.uniform_(-0.5, 0.5)
            m.running_var.uniform_(0.5, 2.0)
    net.eval()
    folded = fold_batchnorm(net)
    kinds = [type(m).__name__ for m in folded]
    assert kinds == ["Conv2d", "Identity", "ReLU", "BatchNorm2d", "Conv2d"]  # no conv before it
    x = torch.randn(2, 2, 4, 4)
    with torch.no_grad():
        torch.testing.assert_close(folded(x), net(x), rtol=1e-5, atol=1e-6)
    assert count_batchnorm(net) == 2  # the original untouched
