"""The loss-term interface: one small object per loss, built by Hydra through ``_target_``.

There is no registry: a config lists terms such as
``{_target_: motionnet_pl.losses.ClassificationLoss, weight: 1.0}`` and the LightningModule
calls each term and optimises ``sum(term.weight * term(outputs, batch))``, logging each
unweighted value as ``train/loss_<name>``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import torch

from motionnet_pl.models.output import MotionNetOutput


class LossTerm:
    """Base class of the loss terms.

    Attributes:
        name: short identifier, used in the logged key ``train/loss_<name>``.
        weight: non-negative multiplier applied by the LightningModule (not by the term).
        task: the task the term belongs to (default: its name); an MGDA hook balances tasks,
            each the weighted sum of its terms.
        needs_pair: class attribute; ``False`` here. Terms that set it ``True`` (the temporal
            consistency terms) are only given paired train batches, in which ``batch["pair"]``
            holds the second clip's batch (same keys as ``batch``) and
            ``batch["pair"]["outputs"]`` the ``MotionNetOutput`` predicted for that clip.

    Subclasses implement ``forward(outputs, batch)``; calling the term returns its UNWEIGHTED
    value, a 0-dim tensor. Terms must not synchronise host and device (no ``.item()``,
    no numpy, no data-dependent shapes).
    """

    needs_pair: bool = False

    def __init__(self, name: str, weight: float = 1.0, task: str | None = None) -> None:
        if not isinstance(name, str) or not name:
            raise ValueError(f"loss term name must be a non-empty string, got {name!r}")
        if task is not None and (not isinstance(task, str) or not task):
            raise ValueError(f"loss term {name!r}: task must be a non-empty string, got {task!r}")
        self.name = name
        self.task = task or name
        try:
            weight = float(weight)
        except (TypeError, ValueError):
            raise ValueError(
                f"loss term {name!r}: weight must be a number >= 0, got {weight!r}"
            ) from None
        if not math.isfinite(weight) or weight < 0:
            raise ValueError(
                f"loss term {name!r}: weight must be a finite number >= 0, got {weight}"
            )
        self.weight = weight
        # Lookup tables (class weights ...) per (device, dtype), built once: a fresh host->device
        # copy at every step would be a needless transfer.
        self._tables: dict[tuple[str, torch.device, torch.dtype], torch.Tensor] = {}

    def __call__(self, outputs: MotionNetOutput, batch: dict[str, Any]) -> torch.Tensor:
        return self.forward(outputs, batch)

    def forward(self, outputs: MotionNetOutput, batch: dict[str, Any]) -> torch.Tensor:
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, weight={self.weight})"

    # Helpers for subclasses.

    def _weights_tuple(self, field: str, values: Sequence[float], length: int) -> tuple[float, ...]:
        """Validated tuple of ``length`` finite non-negative floats (accepts YAML lists)."""
        try:
            out = tuple(float(v) for v in values)
        except (TypeError, ValueError):
            raise ValueError(
                f"loss term {self.name!r}: {field} must be {length} numbers >= 0, got {values!r}"
            ) from None
        if len(out) != length or not all(math.isfinite(v) and v >= 0 for v in out):
            raise ValueError(
                f"loss term {self.name!r}: {field} must be {length} numbers >= 0, got {values!r}"
            )
        return out

    def _table(self, field: str, like: torch.Tensor) -> torch.Tensor:
        """The tuple attribute ``field`` as a 1-D tensor on ``like``'s device and dtype."""
        key = (field, like.device, like.dtype)
        table = self._tables.get(key)
        if table is None:
            table = torch.tensor(getattr(self, field), dtype=like.dtype, device=like.device)
            self._tables[key] = table
        return table


def check_shape(term: str, field: str, tensor: torch.Tensor, shape: Sequence[int | None]) -> None:
    """Raise ValueError unless ``tensor`` has the dims of ``shape`` (None matches any size)."""
    ok = tensor.dim() == len(shape) and all(
        s is None or s == t for s, t in zip(shape, tensor.shape, strict=True)
    )
    if not ok:
        want = "[" + ", ".join("*" if s is None else str(s) for s in shape) + "]"
        raise ValueError(
            f"loss term {term!r}: {field} has shape {list(tensor.shape)}, expected {want}"
        )
