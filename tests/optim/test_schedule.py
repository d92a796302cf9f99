"""The multi-step schedule with Lightning's and the release's timing."""

from __future__ import annotations

import io
import warnings

import pytest
import torch

from motionnet_pl.optim.schedule import multistep_lr

MILESTONES = [10, 20, 30, 40]


def _optimizer(lr: float = 0.002) -> torch.optim.Optimizer:
    return torch.optim.Adam([torch.nn.Parameter(torch.zeros(1))], lr=lr)


def _release_sequence(epochs: int, milestones: list[int], lr: float) -> list[float]:
    """The release's loop: ``for epoch in 1..N: scheduler.step(); train(epoch)``."""
    opt = _optimizer(lr)
    sched = torch.optim.lr_scheduler.MultiStepLR(opt, milestones=milestones, gamma=0.5)
    out = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # stepping the scheduler before the optimizer
        for _ in range(epochs):
            sched.step()
            out.append(opt.param_groups[0]["lr"])
    return out


def _lightning_sequence(sched, opt, epochs: int) -> list[float]:
    """Lightning's epoch interval: train epoch k at the current rate, then step."""
    out = []
    for _ in range(epochs):
        out.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    return out


@pytest.mark.parametrize(
    ("milestones", "epochs", "lr"),
    [(MILESTONES, 45, 0.002), (MILESTONES, 45, 0.0016), ([20, 40, 50, 65], 70, 0.002)],
)
def test_release_timing_gives_the_release_sequence(milestones, epochs, lr):
    opt = _optimizer(lr)
    ours = _lightning_sequence(multistep_lr(opt, milestones, 0.5, "release"), opt, epochs)
    assert ours == pytest.approx(_release_sequence(epochs, milestones, lr), rel=1e-12)


def test_each_decay_lands_one_epoch_early_under_release_timing():
    opt = _optimizer()
    rel = _lightning_sequence(multistep_lr(opt, MILESTONES, 0.5, "release"), opt, 45)
    opt = _optimizer()
    ours = _lightning_sequence(multistep_lr(opt, MILESTONES, 0.5, "lightning"), opt, 45)
    assert rel[:9] == [0.002] * 9 and rel[9] == pytest.approx(0.001)  # 9 epochs at 0.002
    assert ours[:10] == [0.002] * 10 and ours[10] == pytest.approx(0.001)
    assert rel[39] == pytest.approx(0.002 / 16) and rel[-1] == pytest.approx(0.002 / 16)


def test_lightning_timing_equals_multisteplr():
    opt = _optimizer()
    ours = _lightning_sequence(multistep_lr(opt, MILESTONES, 0.5), opt, 45)
    opt = _optimizer()
    sched = torch.optim.lr_scheduler.MultiStepLR(opt, milestones=MILESTONES, gamma=0.5)
    assert ours == pytest.approx(_lightning_sequence(sched, opt, 45), rel=1e-12)


def test_state_dict_loads_weights_only_and_resumes_the_sequence():
    opt = _optimizer()
    sched = multistep_lr(opt, MILESTONES, 0.5, "release")
    head = _lightning_sequence(sched, opt, 15)
    buf = io.BytesIO()
    torch.save({"sched": sched.state_dict(), "opt": opt.state_dict()}, buf)
    buf.seek(0)
    state = torch.load(buf, weights_only=True)
    opt2 = _optimizer()
    sched2 = multistep_lr(opt2, MILESTONES, 0.5, "release")
    opt2.load_state_dict(state["opt"])
    sched2.load_state_dict(state["sched"])
    tail = _lightning_sequence(sched2, opt2, 30)
    assert head + tail == pytest.approx(_release_sequence(45, MILESTONES, 0.002), rel=1e-12)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"timing": "start"}, "timing must be one of"),
        ({"milestones": [20, 10]}, "increasing epochs"),
        ({"milestones": [0, 10]}, "increasing epochs"),
        ({"gamma": 0.0}, "gamma must be in"),
    ],
)
def test_bad_settings_are_refused_by_name(kwargs, match):
    args = {"milestones": MILESTONES, "gamma": 0.5, "timing": "lightning", **kwargs}
    with pytest.raises(ValueError, match=match):
        multistep_lr(_optimizer(), **args)
