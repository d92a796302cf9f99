"""`motionnet-eval`: evaluate a checkpoint (ours or the authors' release), or an MLflow run's
logged model (``run_id=...``), on the test split, as a new MLflow run."""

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
from motionnet_pl.training.precision import resolve_precision


def evaluate(cfg: DictConfig) -> dict[str, Any]:
    """Load the checkpoint, test, print and log the table (``MLFLOW_TRACKING_URI`` kept)."""
    from motionnet_pl.tracking.store import tracking_env_kept

    with tracking_env_kept():
        return _evaluate(cfg)


def _evaluate(cfg: DictConfig) -> dict[str, Any]:
    from motionnet_pl.checkpoints.loader import apply_checkpoint_config, check_fits, load_weights
    from motionnet_pl.config.schema import check_eval_source
    from motionnet_pl.tracking.runs import job_overrides, log_config, log_run_metadata
    from motionnet_pl.training.callbacks import BEVFigureLogger

    check_eval_source(cfg)  # each job: a checkpoint or a run
    out_dir = Path(cfg.paths.output_dir)
    if cfg.get("run_id"):
        ckpt, source = run_checkpoint(cfg, out_dir / "source_model"), str(cfg.run_id)
    else:
        ckpt = cfg.ckpt_path
        source = checkpoint_run_id(ckpt)
    fmt = cfg.get("checkpoint_format", "auto")
    # The checkpoint's own model, grid, frames, world and postprocess (the command line wins).
    if fmt != "official":
        apply_checkpoint_config(cfg, ckpt, job_overrides())
    validate_job_config(cfg)  # before any run is opened or file written
    check_fits(ckpt, cfg.model, fmt)  # another architecture: one line, before the run
    resolve_precision(cfg)  # speed.precision=auto: what this machine runs fast
    print_config(cfg)
    if cfg.get("seed") is not None:
        L.seed_everything(cfg.seed, workers=True)
    module = build_module(cfg)
    fmt = load_weights(module, ckpt, fmt)
    datamodule = instantiate(cfg.data)
    loggers, logger = build_loggers(cfg)
    figures = BEVFigureLogger(str(out_dir / "figures"), num_val=0, num_test=cfg.get("figures", 4))
    trainer = instantiate(cfg.trainer, logger=loggers or False, callbacks=[figures])
    if logger is not None:
        log_config(logger, cfg, out_dir)
        logger.experiment.set_tag(logger.run_id, "checkpoint_format", fmt)
        if source:  # a new run that names the one its weights came from
            logger.experiment.set_tag(logger.run_id, "source_run_id", source)
    results = run_test_and_report(cfg, trainer, module, datamodule, logger)
    if logger is not None:
        log_run_metadata(logger, datamodule, out_dir)
    return results


def run_checkpoint(cfg: DictConfig, dst: Path) -> str:
    """The checkpoint of MLflow run ``cfg.run_id`` (its logged model, else its checkpoint
    artifact: ``tracking.model.run_model_checkpoint``), downloaded into ``dst``, from the store
    of the MLflow logger (``logger.tracking_uri``, else ``MLFLOW_TRACKING_URI``)."""
    from motionnet_pl.tracking.loggers import mlflow_logger_node
    from motionnet_pl.tracking.model import run_model_checkpoint
    from motionnet_pl.tracking.store import resolve_tracking_uri

    node = mlflow_logger_node(cfg.get("logger"))
    uri = resolve_tracking_uri(node.get("tracking_uri") if node is not None else None)
    path, what = run_model_checkpoint(uri, str(cfg.run_id), dst)
    print(f"run_id={cfg.run_id}: evaluating {what}", flush=True)
    return str(path)


def checkpoint_run_id(path: str | Path) -> str | None:
    """The MLflow run that wrote the checkpoint at ``path`` (``mlflow_run_id.txt`` beside it,
    written by ``motionnet-train``), or None."""
    from motionnet_pl.training.checkpointing import RUN_ID_FILE

    id_file = Path(path).parent / RUN_ID_FILE
    return (id_file.read_text().strip() or None) if id_file.is_file() else None


def task(cfg: DictConfig) -> None:
    """One job of ``motionnet-eval``: ``evaluate``."""
    evaluate(cfg)


def main() -> None:
    """``motionnet-eval``: errors about the command line or the config are one line, exit 2."""
    run_hydra_app(task, "eval")


if __name__ == "__main__":
    main()
