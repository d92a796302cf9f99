"""`motionnet-eval`: evaluate a checkpoint (ours or the authors' release) on the test split."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import lightning as L
from hydra.utils import instantiate
from omegaconf import DictConfig

from motionnet_pl.apps import run_hydra_app
from motionnet_pl.builders import (
    build_loggers,
    build_module,
    print_config,
    run_test_and_report,
    validate_job_config,
)


def evaluate(cfg: DictConfig) -> dict[str, Any]:
    """Load the checkpoint, test, print and log the table (``MLFLOW_TRACKING_URI`` kept)."""
    from motionnet_pl.tracking.store import tracking_env_kept

    with tracking_env_kept():
        return _evaluate(cfg)


def _evaluate(cfg: DictConfig) -> dict[str, Any]:
    from motionnet_pl.checkpoints.loader import apply_checkpoint_config, load_weights
    from motionnet_pl.tracking.runs import job_overrides, log_config, log_run_metadata
    from motionnet_pl.training.callbacks import BEVFigureLogger

    # The checkpoint's own model, grid, frames, world and postprocess (the command line wins).
    if cfg.get("checkpoint_format", "auto") != "official":
        apply_checkpoint_config(cfg, cfg.ckpt_path, job_overrides())
    validate_job_config(cfg)  # before any run is opened or file written
    print_config(cfg)
    if cfg.get("seed") is not None:
        L.seed_everything(cfg.seed, workers=True)
    out_dir = Path(cfg.paths.output_dir)
    module = build_module(cfg)
    fmt = load_weights(module, cfg.ckpt_path, cfg.get("checkpoint_format", "auto"))
    datamodule = instantiate(cfg.data)
    loggers, logger = build_loggers(cfg)
    figures = BEVFigureLogger(str(out_dir / "figures"), num_val=0, num_test=cfg.get("figures", 4))
    trainer = instantiate(cfg.trainer, logger=loggers or False, callbacks=[figures])
    if logger is not None:
        log_config(logger, cfg, out_dir)
        logger.experiment.set_tag(logger.run_id, "checkpoint_format", fmt)
    results = run_test_and_report(cfg, trainer, module, datamodule, logger)
    if logger is not None:
        log_run_metadata(logger, datamodule, out_dir)
    return results


def task(cfg: DictConfig) -> None:
    """One job of ``motionnet-eval``: ``evaluate``."""
    evaluate(cfg)


def main() -> None:
    """``motionnet-eval``: errors about the command line or the config are one line, exit 2."""
    run_hydra_app(task, "eval")


if __name__ == "__main__":
    main()
