"""load_weights: our Lightning checkpoints and the authors' files, detected by their layout."""

from __future__ import annotations

import functools

import pytest
import torch

from motionnet_pl.checkpoints import CheckpointError, load_weights
from motionnet_pl.losses.terms import MotionLoss
from motionnet_pl.models.official import build_official_architecture, save_official_checkpoint
from motionnet_pl.module import MotionNetModule


def _module(seed: int) -> MotionNetModule:
    torch.manual_seed(seed)
    return MotionNetModule(
        net=build_official_architecture(),
        losses=[MotionLoss()],
        optimizer=functools.partial(torch.optim.Adam, lr=1e-3),
    )


@pytest.mark.parametrize("mgda", [False, True], ids=["model_state_dict", "mgda-two-part"])
def test_the_authors_files_are_detected_and_loaded(tmp_path, mgda):
    source = _module(0)
    path = tmp_path / "release.pth"
    save_official_checkpoint(source.net, path, mgda=mgda)
    target = _module(1)
    assert load_weights(target, path) == "official"
    for (name, a), b in zip(source.state_dict().items(), target.state_dict().values(), strict=True):
        assert torch.equal(a, b), name
    with pytest.raises(CheckpointError, match="not an official checkpoint"):
        torch.save({"state_dict": source.state_dict()}, tmp_path / "ours.ckpt")
        load_weights(target, tmp_path / "ours.ckpt", "official")
