"""Temporal fusion presets, block types and frame counts of the STPN (paper, Tables 2 and 5),
their configs and the experiment files that sweep them."""

from __future__ import annotations

import pytest
import torch
from hydra.utils import instantiate
from omegaconf import OmegaConf

from motionnet_pl.losses.terms import ClassificationLoss, MotionLoss, StateLoss
from motionnet_pl.models.backbones.stpn import STPN, fusion_kernels, split_reduction
from motionnet_pl.models.backbones.temporal import (
    C3DBlock,
    CS3DBlock,
    S3DBlock,
    TSMBlock,
    temporal_shift,
    temporal_window_max,
)
from motionnet_pl.models.blocks import EncoderLevel
from motionnet_pl.models.heads import MotionNetHeads
from motionnet_pl.models.motionnet import MotionNet
from tests.helpers import compose_train, tiny_batch

DEFAULT_PARAMS = 7_946_895
# Narrow widths for the training steps (the layout is the paper's, the widths are not).
NARROW = (8, 16, 16, 16, 16)
# Table 5 rows: (fusion, block) at 5 frames; Table 2 rows: mid fusion, STC, 2..7 frames.
TABLE5 = [("early", "stc"), ("mid", "stc"), ("late", "stc")] + [
    ("mid", b) for b in ("c3d", "s3d", "tsm", "cs3d")
]
TABLE2 = [2, 3, 4, 5, 6, 7]


def _params(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def _full_params(**stpn_args) -> int:
    """Parameters of the full-width network with MotionNet's heads, built on the meta device
    (no memory, no initialisation)."""
    with torch.device("meta"):
        return _params(MotionNet(STPN(**stpn_args), MotionNetHeads()))


def _temporal_conv_params(c: int, k: int = 3) -> int:
    """Conv3d c->c kernel (k, 1, 1) with bias, then BatchNorm3d (weight, bias)."""
    return c * c * k + c + 2 * c


def _conv2d_params(c_in: int, c_out: int) -> int:
    """Conv2d 3x3 with bias, then BatchNorm2d."""
    return c_in * c_out * 9 + c_out + 2 * c_out


def _one_training_step(stpn: STPN, frames: int) -> None:
    """Forward, base losses, backward and one Adam step on a 16 x 16 batch of 2 clips."""
    net = MotionNet(stpn, MotionNetHeads(in_channels=stpn.out_channels, hidden_channels=8))
    batch = tiny_batch(b=2, t=frames, h=16, w=16)
    terms = [ClassificationLoss(), StateLoss(), MotionLoss()]
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    before = [p.detach().clone() for p in net.parameters()]
    net.train()
    out = net(batch["bev"])
    assert out.disp.shape == (2, 20, 2, 16, 16)
    assert out.cls.shape == (2, 5, 16, 16) and out.state.shape == (2, 2, 16, 16)
    loss = sum(term.weight * term(out, batch) for term in terms)
    assert torch.isfinite(loss)
    opt.zero_grad()
    loss.backward()
    assert all(p.grad is not None for p in net.parameters()), "a parameter got no gradient"
    opt.step()
    assert any(not torch.equal(a, p) for a, p in zip(before, net.parameters(), strict=True))


def test_split_reduction_shares_frames_evenly_earlier_first():
    # T - 1 reductions over 2 convs, each kernel = reduction + 1.
    assert split_reduction(5, 2) == (3, 3)
    assert split_reduction(4, 2) == (3, 2)
    assert split_reduction(2, 2) == (2, 1)
    assert split_reduction(7, 2) == (4, 4)
    assert split_reduction(6, 3) == (3, 3, 2)
    assert fusion_kernels("mid", 5) == ((), (3, 3, 0, 0))
    assert fusion_kernels("late", 5) == ((), (0, 0, 3, 3))
    assert fusion_kernels("early", 5) == ((3, 3), (0, 0, 0, 0))


@pytest.mark.parametrize(
    ("fusion", "level_frames", "sizes"),
    [
        ("early", (1, 1, 1, 1), (5, 3, 1, 1, 1, 1, 1)),
        ("mid", (3, 1, 1, 1), (5, 3, 1, 1, 1)),
        ("late", (5, 5, 3, 1), (5, 5, 5, 3, 1)),
    ],
)
def test_fusion_presets_give_the_papers_t1_to_t4(fusion, level_frames, sizes):
    with torch.device("meta"):  # shapes only
        stpn = STPN(fusion=fusion).eval()
    assert stpn.level_frames == level_frames
    assert stpn.temporal_sizes == sizes
    seen = []
    for level in [*stpn.early, *stpn.encoder]:
        level.register_forward_hook(lambda _m, _i, out: seen.append(tuple(out.shape)))
    stpn(torch.rand(1, 5, 13, 32, 32, device="meta"))
    # [B, T, C, H, W] after each early block (no downsampling), then each encoder level.
    early = [(1, t, 32, 32, 32) for t in sizes[1 : 1 + len(stpn.early)]]
    pyramid = [
        (1, t, c, 32 >> (i + 1), 32 >> (i + 1))
        for i, (t, c) in enumerate(zip(level_frames, (64, 128, 256, 512), strict=True))
    ]
    assert seen == early + pyramid


def test_early_fusion_has_no_temporal_convs_in_the_pyramid():
    with torch.device("meta"):
        stpn = STPN(fusion="early")
    assert len(stpn.early) == 2
    assert all(isinstance(level, EncoderLevel) and level.temporal is None for level in stpn.encoder)
    # Two STC blocks at 32 channels (two 2D convs and one temporal conv each) replace the two
    # temporal convs at 64 and 128 channels.
    early = 2 * (2 * _conv2d_params(32, 32) + _temporal_conv_params(32))
    removed = _temporal_conv_params(64) + _temporal_conv_params(128)
    assert _full_params(fusion="early") == DEFAULT_PARAMS - removed + early


def test_default_and_official_layout_unchanged():
    with torch.device("meta"):
        stpn = STPN()
    assert stpn.temporal_kernels == (3, 3, 0, 0) and len(stpn.early) == 0
    assert _full_params() == DEFAULT_PARAMS
    assert not any(k.startswith("early") for k in stpn.state_dict())


def test_tsm_has_no_temporal_weights():
    removed = _temporal_conv_params(64) + _temporal_conv_params(128)
    assert _full_params(block="tsm") == DEFAULT_PARAMS - removed


@pytest.mark.parametrize(
    ("block", "cls"), [("c3d", C3DBlock), ("s3d", S3DBlock), ("tsm", TSMBlock), ("cs3d", CS3DBlock)]
)
def test_block_types_fill_the_mid_fusion_slots(block, cls):
    with torch.device("meta"):
        stpn = STPN(block=block)
    assert [type(level) for level in stpn.encoder] == [cls, cls, EncoderLevel, EncoderLevel]
    assert stpn.level_frames == (3, 1, 1, 1)


def test_block_shapes_and_temporal_kernels():
    x = torch.rand(2, 5, 8, 16, 16)
    for cls in (C3DBlock, S3DBlock, TSMBlock, CS3DBlock):
        assert cls(8, 16, temporal_kernel=3)(x).shape == (2, 3, 16, 8, 8)
        assert cls(8, 16, temporal_kernel=5, stride=1)(x).shape == (2, 1, 16, 16, 16)
        assert cls(8, 16, temporal_kernel=1)(x).shape == (2, 5, 16, 8, 8)
    c3d = C3DBlock(8, 16, temporal_kernel=3)
    assert c3d.units[0].conv.kernel_size == (3, 3, 3) and c3d.units[1].conv.kernel_size == (3, 3, 3)
    assert c3d.units[0].conv.stride == (1, 2, 2) and c3d.units[1].conv.padding == (0, 1, 1)
    s3d = S3DBlock(8, 16, temporal_kernel=3)
    assert [u.conv.kernel_size for u in s3d.units[0]] == [(1, 3, 3), (3, 1, 1)]
    cs3d = CS3DBlock(8, 16, temporal_kernel=2)
    pointwise, depthwise = cs3d.units[1]
    assert pointwise.conv.kernel_size == (1, 1, 1)
    assert depthwise.conv.kernel_size == (2, 3, 3) and depthwise.conv.groups == 16
    with pytest.raises(ValueError, match="needs \\[B, T >= 3"):
        C3DBlock(8, 16, temporal_kernel=3)(torch.rand(1, 2, 8, 8, 8))
    with pytest.raises(ValueError, match="must be >= 1"):
        TSMBlock(8, 16, temporal_kernel=0)


def test_temporal_shift_moves_one_eighth_each_way_zero_padded():
    # [B=1, T=3, C=8, 1, 1]: frame t, channel c holds 10 * (t + 1) + c.
    x = (10.0 * torch.arange(1, 4).view(3, 1) + torch.arange(8.0).view(1, 8)).view(1, 3, 8, 1, 1)
    y = temporal_shift(x, shift_div=8)[0, :, :, 0, 0]
    # Channel 0 takes the next frame's, channel 1 the previous frame's, channels 2.. stay.
    assert y[:, 0].tolist() == [20.0, 30.0, 0.0]
    assert y[:, 1].tolist() == [0.0, 11.0, 21.0]
    assert torch.equal(y[:, 2:], x[0, :, 2:, 0, 0])


def test_temporal_window_max():
    x = torch.tensor([1.0, 5.0, 2.0, 0.0, 3.0]).view(1, 5, 1, 1, 1)
    assert temporal_window_max(x, 3).flatten().tolist() == [5.0, 5.0, 3.0]
    assert temporal_window_max(x, 5).flatten().tolist() == [5.0]


@pytest.mark.parametrize("frames", TABLE2)
def test_frame_count_adapts_the_temporal_kernels(frames):
    by_hand = {2: (2, 1), 3: (2, 2), 4: (3, 2), 5: (3, 3), 6: (4, 3), 7: (4, 4)}
    with torch.device("meta"):
        stpn = STPN(num_frames=frames)
    assert stpn.temporal_kernels == (*by_hand[frames], 0, 0)
    assert stpn.level_frames[1:] == (1, 1, 1)
    _one_training_step(STPN(num_frames=frames, channels=NARROW), frames)


@pytest.mark.parametrize(("fusion", "block"), TABLE5, ids=[f"{f}-{b}" for f, b in TABLE5])
def test_table5_variant_trains_one_step(fusion, block):
    torch.manual_seed(0)
    _one_training_step(STPN(fusion=fusion, block=block, channels=NARROW), 5)


def test_impossible_settings_are_refused():
    with pytest.raises(ValueError, match=r"leave 3 of num_frames=7 frames"):
        STPN(num_frames=7, temporal_kernels=(3, 3, 0, 0))
    with pytest.raises(ValueError, match=r"temporal_kernels\[1\] = 3 must be in \[0, 1\]"):
        STPN(num_frames=3, temporal_kernels=(3, 3, 0, 0))
    with pytest.raises(ValueError, match=r"early_kernels\[0\] = 0 must be in \[1, 5\]"):
        STPN(fusion="early", early_kernels=(0, 5))
    with pytest.raises(ValueError, match="unknown fusion 'middle'"):
        STPN(fusion="middle")
    with pytest.raises(ValueError, match="num_frames must be >= 1, got 0"):
        STPN(num_frames=0)
    with pytest.raises(ValueError, match="unknown temporal block 'x3d'"):
        STPN(block="x3d")


# ------------------------------------------------------------------------------------- configs


@pytest.mark.parametrize(
    ("backbone", "fusion", "cls"),
    [
        ("stpn", "mid", EncoderLevel),
        ("stpn_early", "early", EncoderLevel),
        ("stpn_late", "late", EncoderLevel),
        ("stpn_c3d", "mid", C3DBlock),
        ("stpn_s3d", "mid", S3DBlock),
        ("stpn_tsm", "mid", TSMBlock),
        ("stpn_cs3d", "mid", CS3DBlock),
    ],
)
def test_backbone_configs_build_their_variant(backbone, fusion, cls):
    cfg = compose_train(f"model/backbone={backbone}", "data.num_frames=4")
    with torch.device("meta"):
        stpn = instantiate(cfg.model).backbone
    assert stpn.fusion == fusion and stpn.num_frames == 4
    assert stpn.level_frames[-1] == 1
    blocks = [stpn.encoder[i] for i, k in enumerate(stpn.temporal_kernels) if k > 0]
    assert all(type(b) is cls for b in [*blocks, *stpn.early])


def test_paper_table2_sweeps_frame_counts_and_tags_rows():
    cfg = compose_train("experiment=paper_table2", "row=table2/frames_3")
    rows = cfg.hydra.sweeper.params["row"].split(",")
    assert rows == [f"table2/frames_{n}" for n in range(2, 8)]
    tags = OmegaConf.to_container(cfg.logger.tags, resolve=True)
    assert tags == {"table": "2", "row": "MotionNet (3 frames)"}
    assert cfg.data.num_frames == 3 and cfg.method_name == "MotionNet (3 frames)"
    assert "f3" in cfg.data.cache_dir  # the data side follows the same setting
    with torch.device("meta"):
        assert instantiate(cfg.model).backbone.temporal_sizes == (3, 2, 1, 1, 1)


def test_paper_table5_sweeps_backbones_and_tags_rows():
    cfg = compose_train("experiment=paper_table5", "row=table5/tsm")
    rows = cfg.hydra.sweeper.params["row"].split(",")
    names = ["early", "mid", "late", "c3d", "s3d", "tsm", "cs3d"]
    assert rows == [f"table5/{n}" for n in names]
    tags = OmegaConf.to_container(cfg.logger.tags, resolve=True)
    assert tags == {"table": "5", "row": "Mid fusion (TSM)"}
    assert cfg.method_name == "Mid fusion (TSM)"
    with torch.device("meta"):
        assert type(instantiate(cfg.model).backbone.encoder[0]) is TSMBlock
