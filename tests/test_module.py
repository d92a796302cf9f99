"""The LightningModule sums the terms it is given and evaluates with the metrics."""

from __future__ import annotations

import functools

import pytest
import torch

from motionnet_pl.losses.base import LossTerm
from motionnet_pl.losses.terms import ClassificationLoss, MotionLoss, StateLoss
from motionnet_pl.models.heads import MotionNetHeads
from motionnet_pl.models.motionnet import MotionNet
from motionnet_pl.models.stpn import STPN
from motionnet_pl.module import MotionNetModule


def tiny_batch(b: int = 2, t: int = 5, z: int = 13, h: int = 16, w: int = 16) -> dict:
    g = torch.Generator().manual_seed(0)
    cat = torch.zeros(b, 5, h, w)
    cat[:, 0] = 1.0
    cat[:, 0, 4:8, 4:8] = 0.0
    cat[:, 1, 4:8, 4:8] = 1.0
    disp = torch.zeros(b, 20, 2, h, w)
    steps = torch.arange(1, 21, dtype=torch.float32) * 0.05
    disp[:, :, 0, 4:8, 4:8] = steps[None, :, None, None]
    state = torch.zeros(b, h, w, dtype=torch.int64)
    state[:, 4:8, 4:8] = 1
    return {
        "bev": (torch.rand(b, t, z, h, w, generator=g) > 0.9).float(),
        "disp": disp,
        "valid": torch.ones(b, 20, h, w, dtype=torch.bool),
        "cat": cat,
        "non_empty": torch.ones(b, h, w, dtype=torch.bool),
        "instance": torch.zeros(b, h, w, dtype=torch.int64),
        "state": state,
        "clip_id": [f"c{i}" for i in range(b)],
    }


class ConstantTerm(LossTerm):
    """A user-defined term: a constant, to check the module's weighted sum."""

    def __init__(self, value: float, weight: float = 1.0, name: str = "const"):
        super().__init__(name=name, weight=weight)
        self.value = value

    def __call__(self, outputs, batch):
        return outputs.disp.sum() * 0.0 + self.value


def make_module(terms) -> MotionNetModule:
    net = MotionNet(STPN(in_channels=13, num_frames=5), MotionNetHeads(in_channels=32))
    return MotionNetModule(
        net=net,
        losses=terms,
        optimizer=functools.partial(torch.optim.Adam, lr=1e-3),
        metrics={"border": 2},
    )


def test_total_is_the_weighted_sum_of_the_terms():
    module = make_module({"a": ConstantTerm(2.0, 0.5, "a"), "b": ConstantTerm(3.0, 2.0, "b")})
    batch = tiny_batch()
    total, values = module.compute_losses(module(batch["bev"]), batch)
    assert values["a"].item() == pytest.approx(2.0)
    assert values["b"].item() == pytest.approx(3.0)
    assert total.item() == pytest.approx(0.5 * 2.0 + 2.0 * 3.0)


def test_pair_terms_are_left_out_of_single_clip_evaluation():
    class PairTerm(ConstantTerm):
        needs_pair = True

    module = make_module([ConstantTerm(1.0, 1.0, "a"), PairTerm(5.0, 1.0, "p")])
    batch = tiny_batch()
    total, values = module.compute_losses(module(batch["bev"]), batch, single_clip=True)
    assert set(values) == {"a"} and total.item() == pytest.approx(1.0)
    assert module.needs_pair


def test_duplicate_or_missing_terms_are_refused():
    with pytest.raises(ValueError, match="unique"):
        make_module([ConstantTerm(1.0, name="x"), ConstantTerm(2.0, name="x")])
    with pytest.raises(ValueError, match="no loss terms"):
        make_module([])


def test_training_steps_reduce_the_base_loss():
    torch.manual_seed(0)
    module = make_module([ClassificationLoss(), StateLoss(), MotionLoss()])
    batch = tiny_batch()
    opt = torch.optim.Adam(module.parameters(), lr=2e-3)
    module.train()
    losses = []
    for _ in range(8):
        opt.zero_grad()
        total, _ = module.compute_losses(module(batch["bev"]), batch)
        total.backward()
        opt.step()
        losses.append(total.item())
    assert losses[-1] < 0.7 * losses[0]
