"""Evaluation metrics of MotionNet (SPEC section 5) as a torchmetrics ``Metric``."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torchmetrics import Metric
from torchmetrics.utilities import dim_zero_cat

from motionnet_pl.data.classes import CLASS_NAMES, NUM_CLASSES

MOTION_GROUPS: tuple[str, ...] = ("static", "slow", "fast")


# The release's evaluation horizons, in future sweeps (0.05 s each): 0.2, 0.4, ..., 1.0 s.
HORIZONS: tuple[int, ...] = (4, 8, 12, 16, 20)


SWEEP_SECONDS = 0.05


def horizon_suffix(step: int) -> str:
    """``_0.2s`` for future sweep 4: the suffix of the horizon keys (``err_fast_mean_0.2s``)."""
    return f"_{step * SWEEP_SECONDS:.1f}s"


def horizon_keys(horizons: Sequence[int] = HORIZONS) -> tuple[str, ...]:
    """``err_<group>_<mean|median>_<t>s`` for every horizon, group and statistic."""
    return tuple(
        f"err_{g}_{stat}{horizon_suffix(h)}"
        for h in horizons
        for g in MOTION_GROUPS
        for stat in ("mean", "median")
    )


def _median(x: torch.Tensor) -> torch.Tensor:
    """Median of a 1-D tensor, the mean of the two middle values for an even count (as numpy).

    ``torch.median`` returns the lower middle value, and ``torch.quantile`` refuses inputs of
    more than 2**24 elements (a test split pools far more static cells), hence ``kthvalue``.
    """
    n = x.numel()
    lo = torch.kthvalue(x, (n + 1) // 2).values
    hi = torch.kthvalue(x, n // 2 + 1).values
    return (lo + hi) / 2


class MotionNetMetrics(Metric):
    """Motion errors per speed group and classification accuracies, pooled over clips.

    ``update(pred_disp, cls_logits, target_disp, valid, cat, non_empty)`` takes
    ``pred_disp [B, S, 2, H, W]`` (absolute, metres, already jitter-suppressed, S = 20 steps),
    ``cls_logits [B, C, H, W]``, ``target_disp [B, S, 2, H, W]`` (absolute), ``valid [B, S, H, W]``,
    ``cat [B, C, H, W]`` (soft) and ``non_empty [B, H, W]``.

    Evaluated region: the centre of the grid, ``border`` cells dropped on each side (240 x 240 of
    256 x 256 with the default 8).

    Motion, at step ``eval_step`` (default the last one, 1.0 s), on non-empty cells valid at that
    step: *static* cells have a ground-truth displacement norm <= ``static_threshold`` at every
    step; the other cells are *slow* when their ``eval_step`` ground-truth norm is in
    ``[0, speed_bins[0])`` and *fast* when in ``[speed_bins[0], speed_bins[1])`` (faster cells are
    not evaluated). Per group the mean and median of the L2 error (metres), pooled over all
    cells of all clips; NaN for a group without cells.

    At each of ``horizons`` (future sweeps, 1-based; default 0.2, 0.4, ..., 1.0 s) the same
    groups as the release's evaluation: static cells as above, slow and fast by the 1.0 s (last
    step) ground-truth norm, on the non-empty cells valid at that horizon, the error at that
    horizon: keys ``err_<group>_<mean|median>_<t>s`` (``horizon_keys``; NaN for a horizon beyond
    the clips' future steps). At 1.0 s they equal the headline keys.

    Classification, on non-empty cells whose target is one-hot (max >= 1 - 1e-6): per-class
    accuracy from the pooled confusion matrix (NaN for an absent class), ``mca`` = mean of the
    accuracies of the classes present, ``oa`` = mean over clips of each clip's accuracy (clips
    without evaluated cells not counted), independent of how clips are batched.

    ``compute()`` returns a dict of 0-dim float tensors: ``err_{static,slow,fast}_{mean,median}``
    (metres), ``acc_<class name>``, ``mca`` and ``oa`` (in [0, 1]).

    The per-cell errors are kept as list states (concatenated across processes on sync); the
    confusion matrix and the per-clip accuracy sum and clip count are sum states.
    """

    is_differentiable = False
    higher_is_better = None
    full_state_update = False

    def __init__(
        self,
        border: int = 8,
        static_threshold: float = 0.01,
        speed_bins: Sequence[float] = (5.0, 20.0),
        num_classes: int = NUM_CLASSES,
        eval_step: int = -1,
        horizons: Sequence[int] = HORIZONS,
        **kwargs,
    ) -> None:
        super().__init__(**kwargs)
        horizons = tuple(int(h) for h in horizons)
        if any(h < 1 for h in horizons) or len(set(horizons)) != len(horizons):
            raise ValueError(
                f"MotionNetMetrics: horizons must be distinct future sweeps >= 1, got {horizons}"
            )
        self.horizons = horizons
        # The horizon whose errors are the headline's (set by update; not a synced state: every
        # process sees the same future length).
        self._headline_horizon: int | None = None
        if int(border) != border or border < 0:
            raise ValueError(f"MotionNetMetrics: border must be an integer >= 0, got {border!r}")
        speed_bins = tuple(float(v) for v in speed_bins)
        if len(speed_bins) != 2 or not 0 < speed_bins[0] < speed_bins[1]:
            raise ValueError(
                f"MotionNetMetrics: speed_bins must be (slow_max, fast_max) with "
                f"0 < slow_max < fast_max, got {speed_bins!r}"
            )
        if not math.isfinite(static_threshold) or static_threshold < 0:
            raise ValueError(
                f"MotionNetMetrics: static_threshold must be >= 0, got {static_threshold!r}"
            )
        if num_classes < 1:
            raise ValueError(f"MotionNetMetrics: num_classes must be >= 1, got {num_classes!r}")
        self.border = int(border)
        self.static_threshold = float(static_threshold)
        self.speed_bins = speed_bins
        self.num_classes = int(num_classes)
        self.eval_step = int(eval_step)
        if self.num_classes == NUM_CLASSES:
            self.class_names = CLASS_NAMES
        else:
            self.class_names = tuple(f"class{i}" for i in range(self.num_classes))

        for group in MOTION_GROUPS:
            self.add_state(f"err_{group}", default=[], dist_reduce_fx="cat")
            for h in self.horizons:
                self.add_state(f"err_{group}_h{h}", default=[], dist_reduce_fx="cat")
        self.add_state(
            "confusion",
            default=torch.zeros(self.num_classes, self.num_classes, dtype=torch.long),
            dist_reduce_fx="sum",
        )
        self.add_state(
            "clip_acc_sum", default=torch.zeros((), dtype=torch.float64), dist_reduce_fx="sum"
        )
        self.add_state(
            "clip_count", default=torch.zeros((), dtype=torch.long), dist_reduce_fx="sum"
        )

    def _check(self, pred_disp, cls_logits, target_disp, valid, cat, non_empty) -> None:
        if pred_disp.dim() != 5 or pred_disp.shape[2] != 2:
            raise ValueError(
                f"MotionNetMetrics.update: pred_disp must be [B, S, 2, H, W], "
                f"got {list(pred_disp.shape)}"
            )
        b, s, _, h, w = pred_disp.shape
        c = self.num_classes
        expected = {
            "cls_logits": (cls_logits, (b, c, h, w)),
            "target_disp": (target_disp, (b, s, 2, h, w)),
            "valid": (valid, (b, s, h, w)),
            "cat": (cat, (b, c, h, w)),
            "non_empty": (non_empty, (b, h, w)),
        }
        for field, (tensor, shape) in expected.items():
            if tuple(tensor.shape) != shape:
                raise ValueError(
                    f"MotionNetMetrics.update: {field} has shape {list(tensor.shape)}, "
                    f"expected {list(shape)} (B, S, H, W from pred_disp, C = {c})"
                )
        if not -s <= self.eval_step < s:
            raise ValueError(
                f"MotionNetMetrics: eval_step {self.eval_step} out of range for {s} steps"
            )
        if 2 * self.border >= min(h, w):
            raise ValueError(
                f"MotionNetMetrics: border {self.border} leaves no cell of a {h} x {w} grid"
            )

    def update(
        self,
        pred_disp: torch.Tensor,
        cls_logits: torch.Tensor,
        target_disp: torch.Tensor,
        valid: torch.Tensor,
        cat: torch.Tensor,
        non_empty: torch.Tensor,
    ) -> None:
        """Add a batch of clips (layouts in the class docstring)."""
        self._check(pred_disp, cls_logits, target_disp, valid, cat, non_empty)
        _, _, _, h, w = pred_disp.shape
        k = self.border
        centre = torch.zeros((h, w), dtype=torch.bool, device=pred_disp.device)
        centre[k : h - k, k : w - k] = True
        region = non_empty.bool() & centre

        # Motion.
        target_disp = target_disp.to(pred_disp.dtype)
        gt_norm = torch.linalg.vector_norm(target_disp, dim=2)  # [B, S, H, W]
        static = (gt_norm <= self.static_threshold).all(dim=1)
        speed = gt_norm[:, self.eval_step]
        error = torch.linalg.vector_norm(
            pred_disp[:, self.eval_step] - target_disp[:, self.eval_step], dim=1
        )
        evaluated = region & valid[:, self.eval_step].bool()
        slow_max, fast_max = self.speed_bins
        groups = {
            "static": static,
            "slow": ~static & (speed >= 0) & (speed < slow_max),
            "fast": ~static & (speed >= slow_max) & (speed < fast_max),
        }
        for group, mask in groups.items():
            getattr(self, f"err_{group}").append(error[evaluated & mask].float())
        # The release's horizons: groups by the last step's norm, validity and error per step.
        # With the headline at the last step, that horizon is the headline: its states serve it.
        steps = target_disp.shape[1]
        headline_is_last = self.eval_step % steps == steps - 1
        if headline_is_last:
            self._headline_horizon = steps
            by_last = groups
        else:
            last = gt_norm[:, -1]
            by_last = {
                "static": static,
                "slow": ~static & (last >= 0) & (last < slow_max),
                "fast": ~static & (last >= slow_max) & (last < fast_max),
            }
        for step in self.horizons:
            if step > steps or (headline_is_last and step == steps):
                continue  # beyond a shorter future (its keys stay NaN), or the headline's
            i = step - 1
            at = region & valid[:, i].bool()
            err = torch.linalg.vector_norm(pred_disp[:, i] - target_disp[:, i], dim=1)
            for group, mask in by_last.items():
                getattr(self, f"err_{group}_h{step}").append(err[at & mask].float())

        # Classification.
        one_hot = cat.max(dim=1).values >= 1 - 1e-6
        cls_mask = region & one_hot
        gt_cls = cat.argmax(dim=1)
        pred_cls = cls_logits.argmax(dim=1)
        c = self.num_classes
        pairs = (gt_cls * c + pred_cls).flatten()
        self.confusion += (
            torch.zeros(c * c, dtype=torch.long, device=pairs.device)
            .scatter_add_(0, pairs, cls_mask.flatten().long())
            .view(c, c)
        )
        correct = ((gt_cls == pred_cls) & cls_mask).sum(dim=(1, 2))
        count = cls_mask.sum(dim=(1, 2))
        present = count > 0
        clip_acc = correct.double() / count.clamp(min=1).double()
        self.clip_acc_sum += torch.where(present, clip_acc, 0.0).sum()
        self.clip_count += present.sum()

    def compute(self) -> dict[str, torch.Tensor]:
        """The metrics dict (keys and units in the class docstring); NaN where undefined."""
        out: dict[str, torch.Tensor] = {}
        for group in MOTION_GROUPS:
            out.update(self._stats(f"err_{group}", f"err_{group}", ""))
        for step in self.horizons:
            for group in MOTION_GROUPS:
                state = f"err_{group}" if step == self._headline_horizon else f"err_{group}_h{step}"
                out.update(self._stats(state, f"err_{group}", horizon_suffix(step)))
        confusion = self.confusion.double()
        per_class = confusion.diagonal() / confusion.sum(dim=1)  # 0 / 0 = NaN for absent classes
        for name, acc in zip(self.class_names, per_class, strict=True):
            out[f"acc_{name}"] = acc
        out["mca"] = torch.nanmean(per_class)
        out["oa"] = self.clip_acc_sum / self.clip_count.double()
        return out

    def _stats(self, state: str, prefix: str, suffix: str) -> dict[str, torch.Tensor]:
        """``{prefix}_mean{suffix}`` and ``{prefix}_median{suffix}`` of a list state; NaN empty."""
        errors = getattr(self, state)
        errors = dim_zero_cat(errors) if len(errors) else torch.zeros(0, device=self.device)
        if errors.numel():
            return {
                f"{prefix}_mean{suffix}": errors.mean(),
                f"{prefix}_median{suffix}": _median(errors),
            }
        nan = torch.tensor(float("nan"), device=errors.device)
        return {f"{prefix}_mean{suffix}": nan, f"{prefix}_median{suffix}": nan.clone()}
