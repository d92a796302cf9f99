"""The supervised loss terms of MotionNet (SPEC section 4, official settings).

All terms take ``outputs`` (``MotionNetOutput``: ``disp [B, 20, 2, H, W]`` relative offsets,
``cls [B, 5, H, W]`` and ``state [B, 2, H, W]`` logits) and a batch with ``disp [B, 20, 2, H, W]``
(absolute, metres), ``valid [B, 20, H, W]`` bool, ``cat [B, 5, H, W]`` soft float,
``non_empty [B, H, W]`` bool and ``state [B, H, W]`` int64 (0 static, 1 moving).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
import torch.nn.functional as F

from motionnet_pl.data.classes import NUM_CLASSES
from motionnet_pl.losses.base import LossTerm, check_shape
from motionnet_pl.models.output import MotionNetOutput

OFFICIAL_CLASS_WEIGHTS: tuple[float, ...] = (0.005, 1.0, 1.0, 1.0, 1.0)
OFFICIAL_STATE_WEIGHTS: tuple[float, ...] = (0.005, 1.0)


def _cell_class_weight(term: LossTerm, cat: torch.Tensor) -> torch.Tensor:
    """[B, H, W] weight of each cell's ground-truth class: ``class_weights[argmax cat]``.

    ``torch.argmax`` returns the first maximum, so ties go to the lowest class index, as in the
    targets (a 50/50 background/vehicle cell is background).
    """
    return term._table("class_weights", cat)[cat.argmax(dim=1)]


def _masked_mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Sum of ``values`` over ``mask`` divided by the number of masked entries (0 when none)."""
    # ``where`` rather than a product: masked-out entries may hold anything, NaN included.
    total = torch.where(mask.bool(), values, values.new_zeros(())).sum()
    return total / mask.sum().to(values.dtype).clamp(min=1.0)


class ClassificationLoss(LossTerm):
    """Weighted soft cross-entropy of the class logits over the non-empty cells.

    Per cell ``-sum_c cat_c * log_softmax(cls)_c``, times ``class_weights[argmax cat]``; summed
    over the non-empty cells and divided by their number (0 for a batch without any).
    """

    def __init__(
        self,
        weight: float = 1.0,
        class_weights: Sequence[float] = OFFICIAL_CLASS_WEIGHTS,
        name: str = "cls",
    ) -> None:
        super().__init__(name, weight)
        self.class_weights = self._weights_tuple("class_weights", class_weights, NUM_CLASSES)

    def forward(self, outputs: MotionNetOutput, batch: dict[str, Any]) -> torch.Tensor:
        cat, non_empty = batch["cat"], batch["non_empty"]
        b, _, h, w = cat.shape
        check_shape(self.name, "batch['cat']", cat, (b, NUM_CLASSES, h, w))
        check_shape(self.name, "outputs.cls", outputs.cls, (b, NUM_CLASSES, h, w))
        check_shape(self.name, "batch['non_empty']", non_empty, (b, h, w))
        cat = cat.to(outputs.cls.dtype)
        ce = -(cat * F.log_softmax(outputs.cls, dim=1)).sum(dim=1)
        return _masked_mean(ce * _cell_class_weight(self, cat), non_empty)


class StateLoss(LossTerm):
    """Weighted cross-entropy of the motion-state logits over the non-empty cells.

    Per cell ``CE(state logits, state)`` times ``state_weights[state]``; summed over the
    non-empty cells and divided by their number (0 for a batch without any).
    """

    def __init__(
        self,
        weight: float = 1.0,
        state_weights: Sequence[float] = OFFICIAL_STATE_WEIGHTS,
        name: str = "state",
    ) -> None:
        super().__init__(name, weight)
        self.state_weights = self._weights_tuple("state_weights", state_weights, 2)

    def forward(self, outputs: MotionNetOutput, batch: dict[str, Any]) -> torch.Tensor:
        state, non_empty = batch["state"], batch["non_empty"]
        b, h, w = state.shape
        check_shape(self.name, "outputs.state", outputs.state, (b, 2, h, w))
        check_shape(self.name, "batch['non_empty']", non_empty, (b, h, w))
        # Empty cells carry state 0 and are masked out; clamping keeps a stray label from
        # indexing out of range on the device, where it could not be reported without a sync.
        target = state.long().clamp(0, 1)
        ce = F.cross_entropy(outputs.state, target, reduction="none")
        weights = self._table("state_weights", ce)[target]
        return _masked_mean(ce * weights, non_empty)


class MotionLoss(LossTerm):
    """Class-weighted smooth L1 on the displacements of the valid (cell, step) entries.

    Per (cell, step) the smooth L1 (beta 1) of x plus that of y, times
    ``class_weights[argmax cat]``; summed over the valid entries and divided by their number.
    With ``absolute=True`` the prediction is ``outputs.absolute_disp()`` (cumulative sum of the
    predicted relative offsets); with ``absolute=False`` ``outputs.disp`` is taken to be the
    absolute displacement itself (direct regression) and compared as it is.
    """

    def __init__(
        self,
        weight: float = 1.0,
        class_weights: Sequence[float] = OFFICIAL_CLASS_WEIGHTS,
        absolute: bool = True,
        name: str = "motion",
    ) -> None:
        super().__init__(name, weight)
        self.class_weights = self._weights_tuple("class_weights", class_weights, NUM_CLASSES)
        self.absolute = bool(absolute)

    def forward(self, outputs: MotionNetOutput, batch: dict[str, Any]) -> torch.Tensor:
        target, valid, cat = batch["disp"], batch["valid"], batch["cat"]
        b, steps, _, h, w = target.shape
        check_shape(self.name, "batch['disp']", target, (b, steps, 2, h, w))
        check_shape(self.name, "outputs.disp", outputs.disp, (b, steps, 2, h, w))
        check_shape(self.name, "batch['valid']", valid, (b, steps, h, w))
        check_shape(self.name, "batch['cat']", cat, (b, NUM_CLASSES, h, w))
        pred = outputs.absolute_disp() if self.absolute else outputs.disp
        target = target.to(pred.dtype)
        err = F.smooth_l1_loss(pred, target, reduction="none", beta=1.0).sum(dim=2)
        weighted = err * _cell_class_weight(self, cat.to(pred.dtype))[:, None]
        return _masked_mean(weighted, valid)
