"""Jitter suppression of the predicted motion at inference (SPEC section 3).

``JitterSettings`` is the one Python home of its settings and their defaults (the config's
``postprocess`` group holds the same keys); the LightningModule, the fast path, the streaming
predictor and the tools read a checkpoint's ``postprocess`` through ``JitterSettings.from_config``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import torch


@dataclass(frozen=True)
class JitterSettings:
    """Which rules zero a cell's motion (``suppress_jitter``): background class
    (``use_class``), static state (``use_state``), a 1 s displacement of at most ``min_norm``
    metres (None: no such rule)."""

    use_class: bool = True
    use_state: bool = True
    min_norm: float | None = 0.2

    @classmethod
    def from_config(cls, cfg: JitterSettings | Mapping[str, Any] | None) -> JitterSettings:
        """The settings of a ``postprocess`` mapping (missing keys: the defaults; None: all
        defaults). An unknown key is refused by name."""
        if isinstance(cfg, JitterSettings):
            return cfg
        given = dict(cfg or {})
        names = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(given) - set(names))
        if unknown:
            raise ValueError(f"postprocess: unknown key(s) {unknown}; expected some of {names}")
        return cls(**given)

    def as_kwargs(self) -> dict[str, Any]:
        """``suppress_jitter`` keyword arguments."""
        return dataclasses.asdict(self)


DEFAULT_JITTER = JitterSettings()


def suppress_jitter(
    abs_disp: torch.Tensor,
    cls_logits: torch.Tensor,
    state_logits: torch.Tensor | None = None,
    use_class: bool = DEFAULT_JITTER.use_class,
    use_state: bool = DEFAULT_JITTER.use_state,
    min_norm: float | None = DEFAULT_JITTER.min_norm,
) -> torch.Tensor:
    """Zero the motion, at all steps, of cells whose prediction is most likely jitter.

    Args:
        abs_disp: [B, S, 2, H, W] predicted absolute displacements, metres (S = 20 steps).
        cls_logits: [B, C, H, W] class logits; with ``use_class`` cells whose argmax is 0
            (background) are zeroed.
        state_logits: [B, 2, H, W] motion-state logits or None; with ``use_state`` and logits
            given, cells whose argmax is 0 (static) are zeroed. None skips this rule (models
            without a state head).
        min_norm: cells whose displacement norm at the last step (1 s) is <= ``min_norm``
            metres are zeroed; None disables this rule.

    Returns:
        A new [B, S, 2, H, W] tensor; the inputs are not modified.
    """
    if abs_disp.dim() != 5 or abs_disp.shape[2] != 2:
        raise ValueError(f"abs_disp must be [B, S, 2, H, W], got shape {list(abs_disp.shape)}")
    b, _, _, h, w = abs_disp.shape
    if cls_logits.dim() != 4 or (cls_logits.shape[0], *cls_logits.shape[2:]) != (b, h, w):
        raise ValueError(
            f"cls_logits must be [{b}, C, {h}, {w}] to match abs_disp, got {list(cls_logits.shape)}"
        )
    if state_logits is not None and tuple(state_logits.shape) != (b, 2, h, w):
        raise ValueError(
            f"state_logits must be [{b}, 2, {h}, {w}] to match abs_disp, "
            f"got {list(state_logits.shape)}"
        )
    keep = torch.ones((b, h, w), dtype=torch.bool, device=abs_disp.device)
    if use_class:
        keep &= cls_logits.argmax(dim=1) != 0
    if use_state and state_logits is not None:
        keep &= state_logits.argmax(dim=1) != 0
    if min_norm is not None:
        keep &= torch.linalg.vector_norm(abs_disp[:, -1], dim=1) > min_norm
    return torch.where(keep[:, None, None], abs_disp, abs_disp.new_zeros(()))
