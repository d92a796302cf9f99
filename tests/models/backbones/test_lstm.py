"""The ConvLSTM encoder-decoder baseline (paper, Table 1) and its config ``model=lstm``."""

from __future__ import annotations

import math

import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.utils import instantiate

from motionnet_pl.config.compose import CONF_DIR
from motionnet_pl.losses.terms import ClassificationLoss, MotionLoss, StateLoss
from motionnet_pl.models.backbones.lstm import ConvLSTM, ConvLSTMEncoderDecoder
from motionnet_pl.models.heads import MotionNetHeads
from motionnet_pl.models.motionnet import MotionNet
from tests.helpers import tiny_batch


def test_convlstm_recursion_by_hand():
    lstm = ConvLSTM(1, 1, kernel_size=1)
    with torch.no_grad():
        lstm.input_conv.weight.zero_()
        lstm.hidden_conv.weight.zero_()
        # Gates i, f, o at bias 0 (sigmoid 1/2), g at atanh(1/2) (tanh 1/2).
        lstm.input_conv.bias.copy_(torch.tensor([0.0, 0.0, 0.0, math.atanh(0.5)]))
    h = lstm(torch.zeros(1, 3, 1, 1, 1))[0, :, 0, 0, 0]
    # c1 = 1/2 * 0 + 1/2 * 1/2 = 0.25; c2 = 0.125 + 0.25 = 0.375; c3 = 0.1875 + 0.25 = 0.4375;
    # h_t = 1/2 tanh(c_t).
    expected = torch.tensor([0.25, 0.375, 0.4375]).tanh() / 2
    assert torch.allclose(h, expected, atol=1e-6)


def test_convlstm_is_causal_oldest_frame_first():
    torch.manual_seed(0)
    lstm = ConvLSTM(2, 3)
    x = torch.rand(1, 4, 2, 5, 5)
    y = x.clone()
    y[:, 3] += 1.0
    hx, hy = lstm(x), lstm(y)
    assert torch.equal(hx[:, :3], hy[:, :3])  # the last frame changes only the last state
    assert not torch.allclose(hx[:, 3], hy[:, 3])


def test_encoder_decoder_shapes_params_and_one_training_step():
    torch.manual_seed(0)
    backbone = ConvLSTMEncoderDecoder(num_frames=3, channels=(8, 16, 16))
    assert backbone.out_channels == 8
    net = MotionNet(backbone, MotionNetHeads(in_channels=8, hidden_channels=8))
    batch = tiny_batch(b=2, t=3, h=16, w=16)
    out = net(batch["bev"])
    assert out.disp.shape == (2, 20, 2, 16, 16) and out.cls.shape == (2, 5, 16, 16)
    loss = sum(t(out, batch) for t in (ClassificationLoss(), StateLoss(), MotionLoss()))
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    opt.zero_grad()
    loss.backward()
    assert all(p.grad is not None for p in net.parameters())
    opt.step()
    with pytest.raises(ValueError, match=r"got \[1, 5, 13, 16, 16\]"):
        backbone(torch.rand(1, 5, 13, 16, 16))
    with pytest.raises(ValueError, match="divisible by 4"):
        backbone(torch.rand(1, 3, 13, 18, 18))


def test_model_lstm_config_composes():
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose("train", overrides=["model=lstm", "data.num_frames=4"])
    with torch.device("meta"):
        net = instantiate(cfg.model)
    assert isinstance(net.backbone, ConvLSTMEncoderDecoder)
    assert net.backbone.num_frames == 4 and net.backbone.in_channels == 13
    assert isinstance(net.heads, MotionNetHeads)
