"""The LightningModule: wraps a network, sums the loss terms it is given, evaluates.

It knows no specific loss term: each term is an object with ``name``, ``weight`` and
``__call__(outputs, batch)`` (see ``motionnet_pl.losses.base``). With train pairs the two clips
of every pair go through the network as one batch of 2B (SPEC section 4): the base terms see
all 2B clips, and the terms that set ``needs_pair`` get clip 1's half with the second clip in
``batch["pair"]`` and its predictions in ``batch["pair"]["outputs"]``.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import lightning as L
import torch
from torch import nn

from motionnet_pl.data.dataset import concat_clips
from motionnet_pl.evaluation.metrics import MotionNetMetrics
from motionnet_pl.models.layout import bev_channels_last, to_channels_last
from motionnet_pl.models.output import MotionNetOutput
from motionnet_pl.models.postprocess import JitterSettings, suppress_jitter


def _run_net(net: nn.Module, channels_last: bool, bev: torch.Tensor) -> MotionNetOutput:
    """``net(bev)``. A channels-last network gets the BEV in channels-last memory and gives its
    outputs back in contiguous memory, where the loss terms run faster; when the module
    compiles, both copies are inside the compiled graph (fused with the casts there)."""
    if not channels_last:
        return net(bev)
    return net(bev_channels_last(bev)).contiguous()


class MotionNetModule(L.LightningModule):
    """Training, validation and test of a MotionNet-style network.

    Args:
        net: maps ``bev [B, T, Z, H, W]`` to a ``MotionNetOutput``.
        losses: loss terms, a list or a name -> term mapping (Hydra gives a mapping).
        optimizer: ``params -> torch.optim.Optimizer`` (a Hydra partial).
        scheduler: ``optimizer -> LRScheduler`` or None (a Hydra partial).
        postprocess: jitter-suppression settings (``JitterSettings`` or its mapping; None:
            its defaults).
        metrics: ``MotionNetMetrics`` keyword arguments (``border``, ...).
        speed_warmup: test batches of size 1 skipped before timing inference.
        channels_last: keep the convolution weights and the BEV input in channels-last memory
            order (oneDNN's native layout on CPU, tensor cores' on GPU; ``speed.channels_last``);
            the network's outputs are made contiguous again for the loss terms.
        compile: ``torch.compile`` the network's forward (and so its backward) for training
            and evaluation: False, True or a mapping of ``torch.compile`` keyword arguments
            (``speed.compile``). The state dict keeps the plain network's names.
        fused_optimizer: build the optimizer with ``fused=True`` (Adam's and AdamW's fused
            implementation; ``speed.fused_optimizer``).
        inference: test with the deployment path instead of the training forward:
            ``motionnet_pl.deploy.fast.compile_for_inference`` keyword arguments (``precision``,
            ``compile``, ...; ``speed.inference``), applied to the network at the start of each
            test epoch. None (default): test with ``forward``. ``precision: int8`` calibrates
            on ``calibration_clips`` clips spread over the datamodule's train split (its
            grid the model's).
        mgda: an MGDA hook (``motionnet_pl.optim.MGDA``) or None. With it, the terms are
            grouped into tasks by their ``task`` attribute (default: their name) and the tasks
            balanced by the hook on the gradients w.r.t. the shared features, so ``net`` must
            expose ``backbone`` and ``heads``; the per-task scales are logged every step as
            ``train/mgda_scale_<task>``.
    """

    def __init__(
        self,
        net: nn.Module,
        losses: Sequence[Any] | Mapping[str, Any],
        optimizer: Callable[..., torch.optim.Optimizer],
        scheduler: Callable[..., Any] | None = None,
        postprocess: JitterSettings | Mapping[str, Any] | None = None,
        metrics: Mapping[str, Any] | None = None,
        speed_warmup: int = 2,
        mgda: Any | None = None,
        channels_last: bool = False,
        compile: bool | Mapping[str, Any] = False,
        fused_optimizer: bool = False,
        inference: Mapping[str, Any] | None = None,
    ) -> None:
        super().__init__()
        self.net = net
        self.channels_last = bool(channels_last)
        if self.channels_last:
            to_channels_last(net)
        # Not an attribute nn.Module registers: the compiled wrapper would add ``_orig_mod``
        # copies of every parameter name to the state dict.
        # Static shapes unless asked otherwise: training, validation and test batches have
        # fixed sizes, a graph each.
        options = {"dynamic": False, **(dict(compile) if isinstance(compile, Mapping) else {})}
        self.__dict__["_compiled_net"] = (
            torch.compile(functools.partial(_run_net, net, self.channels_last), **options)
            if compile
            else None
        )
        self.inference_cfg = dict(inference) if inference is not None else None
        self.fused_optimizer = bool(fused_optimizer)
        self.__dict__["_fast_predictor"] = None
        terms = list(losses.values()) if isinstance(losses, Mapping) else list(losses)
        terms = [t for t in terms if t is not None]
        if not terms:
            raise ValueError("loss: no loss terms configured; expected at least one term")
        names = [t.name for t in terms]
        if len(set(names)) != len(names):
            raise ValueError(f"loss: term names must be unique, got {names}")
        self.loss_terms = terms
        self.mgda = mgda
        if mgda is not None:
            if not (hasattr(net, "backbone") and hasattr(net, "heads")):
                raise ValueError(
                    f"optim.mgda needs a network with shared features (`backbone` and `heads`, "
                    f"as MotionNet); {type(net).__name__} has none: use optim=adam"
                )
            mgda.check_tasks(list(dict.fromkeys(self._task_of(t) for t in terms)))
        self.optimizer_factory = optimizer
        self.scheduler_factory = scheduler
        self.jitter = JitterSettings.from_config(postprocess)
        metric_kwargs = dict(metrics or {})
        self.val_metrics = MotionNetMetrics(**metric_kwargs)
        self.test_metrics = MotionNetMetrics(**metric_kwargs)
        self.speed_warmup = speed_warmup
        self._test_times: list[float] = []
        # The last test evaluation, NaN included (a group with no cells), for reports.
        self.test_results: dict[str, float] = {}
        # The run's config as plain data (checkpoints.checkpoint_config), set by the app and
        # written into every checkpoint so that it can be rebuilt without retyping overrides.
        self.run_config: dict[str, Any] | None = None

    # ------------------------------------------------------------------ forward
    def forward(self, bev: torch.Tensor) -> MotionNetOutput:
        compiled = self.__dict__["_compiled_net"]
        if compiled is not None:
            return compiled(bev)
        return _run_net(self.net, self.channels_last, bev)

    def _layout(self, bev: torch.Tensor) -> torch.Tensor:
        return bev_channels_last(bev) if self.channels_last else bev

    @property
    def needs_pair(self) -> bool:
        return any(getattr(t, "needs_pair", False) for t in self.loss_terms)

    def compute_losses(
        self, outputs: MotionNetOutput, batch: dict[str, Any], single_clip: bool = False
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Weighted sum of the terms and the unweighted value of each.

        ``single_clip`` leaves out the terms that need a train pair (evaluation has none).
        """
        terms = [t for t in self.loss_terms if not (single_clip and getattr(t, "needs_pair", 0))]
        values = {t.name: t(outputs, batch) for t in terms}
        total = sum(t.weight * values[t.name] for t in terms)
        return total, values

    @staticmethod
    def _task_of(term: Any) -> str:
        return getattr(term, "task", None) or term.name

    def _train_batch(self, batch: dict[str, Any]) -> dict[str, Any]:
        """The batch one training forward sees: with train pairs both clips of each pair as one
        batch of 2B (clip 1 of every pair, then clip 2), as the release trains."""
        if "pair" in batch:
            return concat_clips(batch, batch["pair"])
        if self.needs_pair:
            raise ValueError(
                "a loss term needs train pairs but the batch has none: set data.pairs=true"
            )
        return batch

    def _train_values(
        self, outputs: MotionNetOutput, joint: dict[str, Any], batch: dict[str, Any]
    ) -> dict[str, torch.Tensor]:
        """Each term's unweighted value: the base terms over every clip of ``joint``, the
        terms that need pairs on its two halves (``batch`` and ``batch["pair"]``)."""
        if joint is batch:
            return {t.name: t(outputs, batch) for t in self.loss_terms}
        first, second = outputs.split(batch["bev"].shape[0])
        halves = {**batch, "pair": {**batch["pair"], "outputs": second}}
        return {
            t.name: t(first, halves) if getattr(t, "needs_pair", False) else t(outputs, joint)
            for t in self.loss_terms
        }

    def training_step(self, batch: dict[str, Any], batch_idx: int) -> torch.Tensor:
        """One loss over one forward: a single-clip batch of B, or a pair batch of 2B clips (one
        BatchNorm update); under MGDA the tasks' gradients w.r.t. the shared features of it."""
        joint = self._train_batch(batch)
        if self.mgda is None:
            values = self._train_values(self(joint["bev"]), joint, batch)
            total = sum(t.weight * values[t.name] for t in self.loss_terms)
            scales: dict[str, torch.Tensor] = {}
        else:
            feats = self.net.backbone(self._layout(joint["bev"]))
            heads = self.net.heads(feats)
            values = self._train_values(
                heads.contiguous() if self.channels_last else heads, joint, batch
            )
            tasks: dict[str, torch.Tensor] = {}
            for t in self.loss_terms:
                task = self._task_of(t)
                weighted = t.weight * values[t.name]
                tasks[task] = tasks[task] + weighted if task in tasks else weighted
            total, scales = self.mgda.combine(tasks, [feats])
        bs = joint["bev"].shape[0]
        for name, value in values.items():
            self.log(f"train/loss_{name}", value, batch_size=bs)
        for task, scale in scales.items():
            self.log(f"train/mgda_scale_{task}", scale, batch_size=bs)
        self.log("train/loss", total, prog_bar=True, batch_size=bs)
        return total

    # --------------------------------------------------------------- evaluation
    def predict_abs_disp(self, outputs: MotionNetOutput) -> torch.Tensor:
        """Absolute, jitter-suppressed displacement ``[B, 20, 2, H, W]``."""
        return suppress_jitter(
            outputs.absolute_disp(), outputs.cls, outputs.state, **self.jitter.as_kwargs()
        )

    def _evaluate(
        self, batch: dict[str, Any], outputs: MotionNetOutput, metric: MotionNetMetrics, stage: str
    ) -> None:
        bs = batch["bev"].shape[0]
        total, values = self.compute_losses(outputs, batch, single_clip=True)
        # Epoch means over all processes under DDP (reduced once, at the epoch end): every
        # rank then monitors the same val/loss for checkpoints.
        for name, value in values.items():
            self.log(f"{stage}/loss_{name}", value, batch_size=bs, sync_dist=True)
        self.log(f"{stage}/loss", total, batch_size=bs, sync_dist=True)
        metric.update(
            self.predict_abs_disp(outputs),
            outputs.cls,
            batch["disp"],
            batch["valid"],
            batch["cat"],
            batch["non_empty"],
        )

    def validation_step(self, batch: dict[str, Any], batch_idx: int) -> None:
        self._evaluate(batch, self(batch["bev"]), self.val_metrics, "val")

    def on_validation_epoch_end(self) -> None:
        self._log_metrics(self.val_metrics, "val")

    def on_test_epoch_start(self) -> None:
        self._test_times = []
        if self.inference_cfg is not None:
            from motionnet_pl.deploy.fast import compile_for_inference

            self.__dict__["_fast_predictor"] = compile_for_inference(
                self.net, device=self.device, **self._inference_kwargs()
            )

    def _inference_kwargs(self) -> dict[str, Any]:
        """``inference`` with, for int8, the calibration clips (the train split of the
        trainer's datamodule) and the input shape they must have."""
        from motionnet_pl.deploy.quantize import CALIBRATION_CLIPS

        kwargs = dict(self.inference_cfg or {})
        datamodule = getattr(getattr(self, "_trainer", None), "datamodule", None)
        if kwargs.get("precision") != "int8" or datamodule is None:
            return kwargs
        if kwargs.get("calibration") is None:
            clips = kwargs.get("calibration_clips") or CALIBRATION_CLIPS
            kwargs["calibration"] = datamodule.calibration_batches(clips)
        grid = datamodule.grid
        kwargs.setdefault("input_shape", (datamodule.num_frames, grid.Z, grid.H, grid.W))
        return kwargs

    def test_step(self, batch: dict[str, Any], batch_idx: int) -> None:
        timed = batch["bev"].shape[0] == 1 and batch_idx >= self.speed_warmup
        if timed and batch["bev"].is_cuda:
            torch.cuda.synchronize()
        start = time.perf_counter()
        fast = self.__dict__["_fast_predictor"]
        outputs = self(batch["bev"]) if fast is None else fast(batch["bev"])
        if timed:
            if batch["bev"].is_cuda:
                torch.cuda.synchronize()
            self._test_times.append(time.perf_counter() - start)
        self._evaluate(batch, outputs, self.test_metrics, "test")

    def on_test_epoch_end(self) -> None:
        self.test_results = self._log_metrics(self.test_metrics, "test")
        if self._test_times:
            seconds = torch.tensor(self._test_times).median().item()
            self.test_results["s_per_clip"] = seconds
            # Per process, not synced: under DDP ranks may time different numbers of clips.
            self.log("test/seconds_per_clip", seconds)

    def _log_metrics(self, metric: MotionNetMetrics, stage: str) -> dict[str, float]:
        """Log the finite results (MLflow takes no NaN); return them all.

        ``compute()`` already gathers the states of every DDP process, so all ranks log the
        same values and take the same branches (``sync_dist`` then only averages equal values).
        """
        results = {k: float(v) for k, v in metric.compute().items()}
        for key, value in results.items():
            if math.isfinite(value):
                self.log(f"{stage}/{key}", value, sync_dist=True)
        metric.reset()
        return results

    def predict_step(self, batch: dict[str, Any], batch_idx: int) -> dict[str, Any]:
        """``trainer.predict`` on a cache: per clip the absolute, jitter-suppressed motion
        ``disp [B, 20, 2, H, W]`` (metres), the class ``cls [B, H, W]`` and motion state
        ``state [B, H, W]`` (argmax; 1 everywhere for a head without state), and ``clip_id``."""
        outputs = self(batch["bev"])
        return {
            "clip_id": batch.get("clip_id"),
            "disp": self.predict_abs_disp(outputs),
            "cls": outputs.cls.argmax(dim=1),
            "state": outputs.state.argmax(dim=1),
        }

    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        from motionnet_pl.checkpoints.loader import CONFIG_KEY

        if self.run_config is not None:
            checkpoint[CONFIG_KEY] = self.run_config

    # ---------------------------------------------------------------- optimizer
    def configure_optimizers(self):
        if self.fused_optimizer:
            # One kernel per step for all parameters (the per-parameter loop otherwise).
            optimizer = self.optimizer_factory(params=self.parameters(), fused=True)
        else:
            optimizer = self.optimizer_factory(params=self.parameters())
        if self.scheduler_factory is None:
            return optimizer
        scheduler = self.scheduler_factory(optimizer=optimizer)
        return {
            "optimizer": optimizer,
            "lr_scheduler": {"scheduler": scheduler, "interval": "epoch"},
        }
