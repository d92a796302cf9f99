"""Lightning callbacks of a run: BEV figures of a few clips at each validation epoch and test."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import lightning as L
import torch

from motionnet_pl.tracking.runs import (
    log_figure_artifact,
)


class BEVFigureLogger(L.Callback):
    """Log ``num_val`` BEV figures per validation epoch and ``num_test`` at test (0 = off).

    Figures are the first clips of the loader (batch item 0 of batches 0, 1, ...), written as
    ``<out_dir>/<stage>_epoch<NNN>_<clip id>.png`` and uploaded to the logger's MLflow run
    under ``figures/<stage>``. Rank zero only; the extra forward pass runs without gradients.
    """

    def __init__(
        self,
        out_dir: str,
        num_val: int = 2,
        num_test: int = 4,
        every_n_epochs: int = 1,
        arrow_stride: int = 4,
        dpi: int = 80,
    ) -> None:
        if min(num_val, num_test) < 0 or every_n_epochs < 1:
            raise ValueError(
                f"bev_figures: num_val={num_val}, num_test={num_test} must be >= 0 and "
                f"every_n_epochs={every_n_epochs} >= 1"
            )
        self.out_dir = Path(out_dir)
        self.num_val = int(num_val)
        self.num_test = int(num_test)
        self.every_n_epochs = int(every_n_epochs)
        self.arrow_stride = int(arrow_stride)
        self.dpi = int(dpi)
        self.written: list[Path] = []

    def _draw(self, trainer: L.Trainer, pl_module: Any, batch: dict, stage: str) -> None:
        from motionnet_pl.vis.bev import batch_panels, bev_pair_figure

        grid = getattr(trainer.datamodule, "grid", None)
        if grid is None:
            return
        with torch.no_grad():
            outputs = pl_module(batch["bev"][:1])
            pred_disp = pl_module.predict_abs_disp(outputs)
        gt, pred = batch_panels(batch, 0, outputs.cls, pred_disp)
        clip = batch["clip_id"][0]
        fig = bev_pair_figure(gt, pred, grid, dpi=self.dpi, arrow_stride=self.arrow_stride)
        fig.suptitle(f"{stage} epoch {trainer.current_epoch}: {clip}", fontsize=9)
        path = self.out_dir / f"{stage}_epoch{trainer.current_epoch:03d}_{clip}.png"
        log_figure_artifact(trainer.logger, fig, path, f"figures/{stage}")
        self.written.append(path)

    def on_validation_batch_end(
        self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx=0
    ) -> None:
        if (
            batch_idx < self.num_val
            and trainer.is_global_zero
            and not trainer.sanity_checking
            and trainer.current_epoch % self.every_n_epochs == 0
        ):
            self._draw(trainer, pl_module, batch, "val")

    def on_test_batch_end(
        self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx=0
    ) -> None:
        if batch_idx < self.num_test and trainer.is_global_zero:
            self._draw(trainer, pl_module, batch, "test")
