"""The Static Model row: zero motion everywhere on the test split."""

from __future__ import annotations

import torch
from omegaconf import DictConfig, OmegaConf


def evaluate_static(datamodule, metrics_cfg: DictConfig) -> dict[str, float]:
    """The Static Model row: zero motion everywhere, on the test split (no classification).

    One process reads the whole split, so the metric must not gather across DDP processes.
    """
    from motionnet_pl.evaluation.metrics import MotionNetMetrics

    metric = MotionNetMetrics(
        **OmegaConf.to_container(metrics_cfg, resolve=True), sync_on_compute=False
    )
    for batch in datamodule.test_dataloader():
        disp = batch["disp"]
        metric.update(
            torch.zeros_like(disp),
            torch.zeros_like(batch["cat"]),
            disp,
            batch["valid"],
            batch["cat"],
            batch["non_empty"],
        )
    results = {k: float(v) for k, v in metric.compute().items()}
    # The Static Model has no classifier: its accuracy columns stay empty, as in the paper.
    return {k: (v if k.startswith("err_") else float("nan")) for k, v in results.items()}
