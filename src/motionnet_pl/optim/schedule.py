"""Learning-rate schedules by epoch, with the authors' release's timing as an option.

The release calls ``scheduler.step()`` at the START of every epoch, before training it, so a
decay at milestone ``m`` (1-based epochs) is in force from epoch ``m`` on: ``m - 1`` epochs run
at the first rate, not ``m``. Lightning steps an epoch-interval scheduler at the END of each
epoch, so with the same milestones the decay lands one epoch later. ``timing`` picks which:

- ``"lightning"``: the learning rate of 0-based epoch ``k`` is ``lr * gamma ** #{m <= k}``.
- ``"release"``: ``lr * gamma ** #{m <= k + 1}`` (the release's sequence under Lightning).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch.optim.lr_scheduler import LambdaLR

TIMINGS = ("lightning", "release")


class MultiStepFactor:
    """``epoch -> gamma ** (number of milestones <= epoch + offset)``.

    A callable object, not a closure, so that ``LambdaLR.state_dict()`` stores its fields
    (plain numbers, loadable with ``torch.load(weights_only=True)``) in checkpoints.
    """

    def __init__(self, milestones: Sequence[int], gamma: float, offset: int) -> None:
        self.milestones = [int(m) for m in milestones]
        self.gamma = float(gamma)
        self.offset = int(offset)

    def __call__(self, epoch: int) -> float:
        return self.gamma ** sum(m <= epoch + self.offset for m in self.milestones)


def multistep_lr(
    optimizer: torch.optim.Optimizer,
    milestones: Sequence[int],
    gamma: float = 0.5,
    timing: str = "lightning",
) -> LambdaLR:
    """Multiply the learning rate by ``gamma`` at each milestone epoch (see module doc).

    Args:
        optimizer: the optimizer whose parameter groups' ``lr`` is the first rate.
        milestones: increasing epochs (1-based, as the release and ``MultiStepLR`` count).
        gamma: the factor per milestone, in (0, 1].
        timing: ``"lightning"`` (decay after epoch ``m``, as ``MultiStepLR`` stepped per
            epoch end) or ``"release"`` (decay one epoch earlier, as the authors' scripts).
    """
    if timing not in TIMINGS:
        raise ValueError(f"optim.scheduler.timing must be one of {TIMINGS}, got {timing!r}")
    ms = [int(m) for m in milestones]
    if any(b <= a for a, b in zip(ms, ms[1:], strict=False)) or any(m < 1 for m in ms):
        raise ValueError(
            f"optim.scheduler.milestones must be increasing epochs >= 1, got {list(milestones)}"
        )
    if not 0 < float(gamma) <= 1:
        raise ValueError(f"optim.scheduler.gamma must be in (0, 1], got {gamma!r}")
    offset = 1 if timing == "release" else 0
    return LambdaLR(optimizer, MultiStepFactor(ms, gamma, offset))
