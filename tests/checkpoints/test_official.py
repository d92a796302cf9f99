"""Reading and writing checkpoints in the format of the authors' release."""

from __future__ import annotations

import pytest
import torch

from motionnet_pl.checkpoints.official import (
    OfficialCheckpointError,
    build_official_architecture,
    load_official_checkpoint,
    save_official_checkpoint,
)
from tests.helpers import random_bev

_CONV = ("weight", "bias")
_BN = ("weight", "bias", "running_mean", "running_var", "num_batches_tracked")


class _NotATensor:
    """A picklable object that ``torch.load(weights_only=True)`` must refuse."""


def _release_keys() -> set[str]:
    """Every key of the release's MotionNet state dict, listed from its module names."""
    convs = ["conv_pre_1", "conv_pre_2"] + [f"conv{n}_{j}" for n in range(1, 9) for j in (1, 2)]
    bns = ["bn_pre_1", "bn_pre_2"] + [f"bn{n}_{j}" for n in range(1, 9) for j in (1, 2)]
    modules = [(f"stpn.{c}", _CONV) for c in convs] + [(f"stpn.{b}", _BN) for b in bns]
    for n in (1, 2):
        modules += [(f"stpn.conv3d_{n}.conv3d", _CONV), (f"stpn.conv3d_{n}.bn3d", _BN)]
    for head in ("cell_classify", "state_classify", "motion_pred"):
        modules += [(f"{head}.conv1", _CONV), (f"{head}.conv2", _CONV), (f"{head}.bn1", _BN)]
    return {f"module.{m}.{leaf}" for m, leaves in modules for leaf in leaves}


def _random_net(seed: int = 0):
    """The release's architecture with random weights and random BatchNorm statistics."""
    torch.manual_seed(seed)
    net = build_official_architecture()
    with torch.no_grad():
        for module in net.modules():
            if isinstance(module, torch.nn.modules.batchnorm._BatchNorm):
                module.weight.uniform_(0.5, 1.5)
                module.bias.uniform_(-0.2, 0.2)
                module.running_mean.uniform_(-0.2, 0.2)
                module.running_var.uniform_(0.5, 2.0)
                module.num_batches_tracked.fill_(17)
    return net.eval()


def _saved_state(tmp_path) -> dict[str, torch.Tensor]:
    path = tmp_path / "saved.pth"
    save_official_checkpoint(_random_net(), path)
    return torch.load(path, weights_only=True)["model_state_dict"]


def test_round_trip_gives_equal_outputs(tmp_path):
    net = _random_net()
    path = tmp_path / "ckpt.pth"
    save_official_checkpoint(net, path)
    loaded = load_official_checkpoint(path)
    assert not loaded.training
    bev = random_bev(density=0.3)
    with torch.no_grad():
        a, b = net(bev), loaded(bev)
    for field in ("disp", "cls", "state"):
        assert torch.allclose(getattr(a, field), getattr(b, field))
    assert loaded.backbone.encoder[0].convs[0].bn.num_batches_tracked.item() == 17


def test_saved_keys_are_the_release_names(tmp_path):
    state = _saved_state(tmp_path)
    assert set(state) == _release_keys()
    assert len(state) == 167
    assert state["module.stpn.conv_pre_1.weight"].shape == (32, 13, 3, 3)
    assert state["module.stpn.conv3d_1.conv3d.weight"].shape == (64, 64, 3, 1, 1)
    assert state["module.stpn.conv3d_2.bn3d.running_mean"].shape == (128,)
    assert state["module.stpn.conv5_1.weight"].shape == (256, 512 + 256, 3, 3)
    assert state["module.stpn.conv8_1.weight"].shape == (32, 64 + 32, 3, 3)
    assert state["module.motion_pred.conv2.weight"].shape == (40, 32, 1, 1)
    assert state["module.state_classify.conv2.bias"].shape == (2,)


def test_release_motion_channels_are_read_step_major(tmp_path):
    # The release views its 2 * 20 motion channels as [B * 20, 2, H, W]: channel 2 * s + c.
    state = _saved_state(tmp_path)
    state["module.motion_pred.conv2.weight"].zero_()
    state["module.motion_pred.conv2.bias"].copy_(torch.arange(40.0))
    path = tmp_path / "edited.pth"
    torch.save({"model_state_dict": state}, path)
    with torch.no_grad():
        disp = load_official_checkpoint(path)(torch.zeros(1, 5, 13, 16, 16)).disp
    assert disp[0, 3, 0, 5, 5].item() == 6.0
    assert disp[0, 3, 1, 0, 9].item() == 7.0
    assert disp[0, 19, 1, 15, 15].item() == 39.0


def test_keys_without_data_parallel_prefix_and_old_buffers_are_accepted(tmp_path):
    state = _saved_state(tmp_path)
    plain = {
        k.removeprefix("module."): v
        for k, v in state.items()
        if not k.endswith("num_batches_tracked")
    }
    path = tmp_path / "plain.pth"
    torch.save({"model_state_dict": plain, "epoch": 45}, path)
    loaded = load_official_checkpoint(path)
    assert torch.equal(loaded.heads.motion.out.weight, state["module.motion_pred.conv2.weight"])


def test_head_sizes_follow_the_file(tmp_path):
    torch.manual_seed(0)
    path = tmp_path / "ten.pth"
    save_official_checkpoint(build_official_architecture(future_steps=10), path)
    with torch.no_grad():
        out = load_official_checkpoint(path)(random_bev(size=16))
    assert out.disp.shape == (1, 10, 2, 16, 16)


def test_truncated_state_dict_names_missing_keys(tmp_path):
    state = _saved_state(tmp_path)
    del state["module.stpn.conv8_2.weight"]
    del state["module.motion_pred.bn1.running_var"]
    path = tmp_path / "truncated.pth"
    torch.save({"model_state_dict": state}, path)
    with pytest.raises(OfficialCheckpointError, match="2 missing keys") as info:
        load_official_checkpoint(path)
    assert "module.stpn.conv8_2.weight" in str(info.value)
    assert "module.motion_pred.bn1.running_var" in str(info.value)
    assert "truncated.pth" in str(info.value)


def test_other_architecture_lists_unexpected_keys_and_shapes(tmp_path):
    state = _saved_state(tmp_path)
    state["module.stpn.conv9_1.weight"] = torch.zeros(3)
    state["module.stpn.conv5_1.weight"] = torch.zeros(256, 512, 3, 3)
    path = tmp_path / "other.pth"
    torch.save({"model_state_dict": state}, path)
    with pytest.raises(OfficialCheckpointError) as info:
        load_official_checkpoint(path)
    message = str(info.value)
    assert "1 unexpected keys (module.stpn.conv9_1.weight)" in message
    assert "module.stpn.conv5_1.weight: file [256, 512, 3, 3], expected [256, 768, 3, 3]" in message
    assert "missing" not in message


def test_pickled_objects_are_refused(tmp_path):
    path = tmp_path / "pickled.pth"
    torch.save({"model_state_dict": {}, "args": _NotATensor()}, path)
    with pytest.raises(OfficialCheckpointError, match="refused") as info:
        load_official_checkpoint(path)
    assert "Unsupported global" in str(info.value) and "_NotATensor" in str(info.value)


def test_missing_and_foreign_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.pth"):
        load_official_checkpoint(tmp_path / "nope.pth")
    foreign = tmp_path / "foreign.pth"
    torch.save({"state_dict": {"w": torch.zeros(1)}}, foreign)
    with pytest.raises(OfficialCheckpointError, match="foreign checkpoint.*state_dict"):
        load_official_checkpoint(foreign)
    torch.save(torch.zeros(3), foreign)
    with pytest.raises(OfficialCheckpointError, match="foreign checkpoint"):
        load_official_checkpoint(foreign)
    garbage = tmp_path / "garbage.pth"
    garbage.write_bytes(b"not a checkpoint")
    with pytest.raises(OfficialCheckpointError, match="garbage.pth"):
        load_official_checkpoint(garbage)
    not_tensors = tmp_path / "numbers.pth"
    torch.save({"model_state_dict": {"module.stpn.conv_pre_1.weight": 3}}, not_tensors)
    with pytest.raises(OfficialCheckpointError, match="expected a tensor"):
        load_official_checkpoint(not_tensors)


def test_the_mgda_scripts_two_part_files_load(tmp_path):
    """``encoder_state_dict`` (``module.stpn.*``) + ``head_state_dict`` (the heads), as
    ``train_*_MGDA.py`` save them, load to the same network."""
    net = _random_net(3)
    path = tmp_path / "mgda.pth"
    save_official_checkpoint(net, path, mgda=True)
    raw = torch.load(path, weights_only=True)
    assert set(raw) == {"encoder_state_dict", "head_state_dict"}
    encoder, heads = set(raw["encoder_state_dict"]), set(raw["head_state_dict"])
    assert all(k.startswith("module.stpn.") for k in encoder)
    assert {k.split(".")[1] for k in heads} == {"cell_classify", "state_classify", "motion_pred"}
    assert encoder | heads == _release_keys() and not encoder & heads
    loaded = load_official_checkpoint(path)
    bev = random_bev(density=0.3)
    with torch.no_grad():
        a, b = net(bev), loaded(bev)
    for field in ("disp", "cls", "state"):
        torch.testing.assert_close(getattr(a, field), getattr(b, field), rtol=0, atol=0)


def test_mgda_files_are_checked_as_strictly(tmp_path):
    path = tmp_path / "mgda.pth"
    save_official_checkpoint(_random_net(), path, mgda=True)
    raw = torch.load(path, weights_only=True)
    raw["head_state_dict"]["module.stpn.conv_pre_1.weight"] = torch.zeros(32, 13, 3, 3)
    torch.save(raw, path)
    with pytest.raises(OfficialCheckpointError, match="in both 'encoder_state_dict'"):
        load_official_checkpoint(path)
    del raw["head_state_dict"]["module.stpn.conv_pre_1.weight"]
    del raw["head_state_dict"]["module.motion_pred.conv2.weight"]
    torch.save(raw, path)
    with pytest.raises(OfficialCheckpointError, match="missing keys.*motion_pred.conv2.weight"):
        load_official_checkpoint(path)
    torch.save({"encoder_state_dict": raw["encoder_state_dict"], "extra": _NotATensor()}, path)
    with pytest.raises(OfficialCheckpointError, match="refused"):
        load_official_checkpoint(path)
    torch.save({"encoder_state_dict": raw["encoder_state_dict"]}, path)
    with pytest.raises(OfficialCheckpointError, match="foreign checkpoint.*head_state_dict"):
        load_official_checkpoint(path)
