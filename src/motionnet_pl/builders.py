"""From a composed config to the objects of a job: module, loggers, callbacks; fit, test and
report (shared by ``motionnet-train`` and ``motionnet-eval``)."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import lightning as L
import torch
from hydra.utils import instantiate
from lightning.pytorch.callbacks import LearningRateMonitor
from omegaconf import DictConfig, OmegaConf

from motionnet_pl.config.resolvers import register_resolvers
from motionnet_pl.errors import ConfigError
from motionnet_pl.evaluation.static import evaluate_static

log = logging.getLogger(__name__)
register_resolvers()  # configs composed outside the apps (notebooks) resolve too


def build_module(cfg: DictConfig):
    """The network and the LightningModule from the model, loss and optim groups.

    The apps validate the config once, first (``validate_job_config``); a config composed
    by hand (a notebook, a benchmark) is built as it is."""
    from motionnet_pl.training.module import MotionNetModule

    net = instantiate(cfg.model)
    losses = instantiate(cfg.loss.terms)
    optimizer = instantiate(cfg.optim.optimizer)
    scheduler = instantiate(cfg.optim.scheduler) if cfg.optim.get("scheduler") else None
    mgda = instantiate(cfg.optim.mgda) if cfg.optim.get("mgda") else None
    speed = cfg.get("speed") or {}
    compile_opts = speed.get("compile", False)
    if isinstance(compile_opts, DictConfig):
        compile_opts = OmegaConf.to_container(compile_opts, resolve=True)
    return MotionNetModule(
        net=net,
        losses=losses,
        optimizer=optimizer,
        scheduler=scheduler,
        postprocess=OmegaConf.to_container(cfg.postprocess, resolve=True),
        metrics=OmegaConf.to_container(cfg.metrics, resolve=True),
        mgda=mgda,
        channels_last=bool(speed.get("channels_last", False)),
        compile=compile_opts,
        fused_optimizer=bool(speed.get("fused_optimizer", False)),
        inference=(
            OmegaConf.to_container(speed["inference"], resolve=True)
            if speed.get("inference")
            else None
        ),
    )


def validate_job_config(cfg: DictConfig, require_values: bool = True) -> None:
    """Everything checkable before anything is opened or written: mandatory values (unless
    ``require_values=False``: a sweep's config, whose jobs may set them), the top-level keys,
    the logger nodes and the groups' schemas (``schema.validate_config``)."""
    from motionnet_pl.config.schema import validate_config
    from motionnet_pl.config.tree import missing_values
    from motionnet_pl.tracking.loggers import check_logger_config
    from motionnet_pl.tracking.runs import config_tags

    missing = missing_values(cfg) if require_values else []
    if missing:
        raise ConfigError(f"config {missing[0]}: a value is required (give {missing[0]}=...)")
    seed = cfg.get("seed")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int)):
        raise ConfigError(f"config seed={seed!r}: expected an integer or null")
    metric = cfg.get("optimized_metric")
    if metric is not None and not isinstance(metric, str):
        raise ConfigError(f"config optimized_metric={metric!r}: expected a result key or null")
    for key in ("ckpt_path", "init_from"):
        value = cfg.get(key)
        if value is not None and not isinstance(value, str):
            raise ConfigError(f"config {key}={value!r}: expected a checkpoint path or null")
    config_tags(cfg.get("tags"))
    check_logger_config(cfg.get("logger"))
    validate_config(cfg)


def build_loggers(cfg: DictConfig, run_id: str | None = None) -> tuple[list[Any], Any]:
    """``(loggers, the MLflow logger or None)`` of the logger node (``tracking.logger_nodes``).

    The MLflow logger comes first (callbacks upload figures through ``trainer.logger``); its
    store is checked and prepared first (SQLite: a busy timeout, created once under a file
    lock, so the jobs of a multirun can share one), and its calls retry a locked store
    (``tracking.retry``); ``run_id`` continues that run (a resumed job). Without an MLflow
    logger, figures, tables and the model stay in the job's folder.
    """
    from motionnet_pl.tracking.loggers import is_mlflow_logger_class, logger_class, logger_nodes
    from motionnet_pl.tracking.retry import retry_logger_calls
    from motionnet_pl.tracking.runs import config_tags, job_tags
    from motionnet_pl.tracking.store import (
        check_tracking_uri,
        prepare_tracking_store,
        resolve_tracking_uri,
    )

    loggers, mlflow = [], None
    for name, node in logger_nodes(cfg.get("logger")).items():
        if not is_mlflow_logger_class(logger_class(name, node)):
            loggers.append(instantiate(node))
            continue
        uri = resolve_tracking_uri(node.get("tracking_uri"))
        check_tracking_uri(uri)
        uri = prepare_tracking_store(
            uri, node.get("experiment_name"), node.get("artifact_location")
        )
        # Tags: experiment, table, row, git commit, overrides, the sweep's parent run, then
        # the config's `tags` list; tags the logger node sets itself (a row's) win.
        own = node.get("tags")
        own = OmegaConf.to_container(own, resolve=True) if isinstance(own, DictConfig) else own
        tags = {**job_tags(cfg), **config_tags(cfg.get("tags")), **(own or {})}
        mlflow = retry_logger_calls(instantiate(node, tags=tags, tracking_uri=uri, run_id=run_id))
        loggers.insert(0, mlflow)
    if mlflow is None:
        log.info("no MLflow logger: figures, tables and the model stay in %s", cfg.paths.output_dir)
    return loggers, mlflow


def print_config(cfg: DictConfig) -> None:
    """The composed config as a tree, at the start of a job (``print_config=false``: off)."""
    from motionnet_pl.config.tree import config_tree
    from motionnet_pl.tracking.runs import is_rank_zero

    if cfg.get("print_config", True) and is_rank_zero():
        print(config_tree(cfg), flush=True)


def mlflow_logger(loggers: list[Any]) -> Any | None:
    """The MLflow logger among ``loggers`` (``build_loggers`` puts it first), or None."""
    from lightning.pytorch.loggers import MLFlowLogger

    return next((lg for lg in loggers if isinstance(lg, MLFlowLogger)), None)


def build_callbacks(cfg: DictConfig, has_logger: bool = True) -> list[Any]:
    """The callbacks group; the LR monitor needs a logger and is left out without one."""
    callbacks = [instantiate(c) for c in (cfg.get("callbacks") or {}).values() if c is not None]
    if not has_logger:
        callbacks = [c for c in callbacks if not isinstance(c, LearningRateMonitor)]
    return callbacks


def report(cfg: DictConfig, logger, rows: dict[str, dict[str, float]], out_dir: Path) -> str:
    """Print the SPEC section 5 table, write it as Markdown/JSON, log it to MLflow."""
    from motionnet_pl.evaluation.table import format_horizon_table, format_table
    from motionnet_pl.tracking.runs import log_artifact, write_table

    table = format_table(rows)
    horizons = format_horizon_table(rows)
    if horizons:
        table += (
            "\nErrors at every horizon (the release's evaluation; 1.0 s is the table above):\n\n"
        )
        table += horizons
    for path in write_table(rows, table, out_dir):
        log_artifact(logger, path)
    print("\n" + table + "\n", flush=True)
    return table


def run_test_and_report(
    cfg: DictConfig, trainer: L.Trainer, module: Any, datamodule: Any, logger: Any | None
) -> dict[str, Any]:
    """Test ``module``; then, on rank 0, the Static Model row (``baseline_static``) beside
    the module's (``method_name``) and the report table (``report``, into the job's folder
    and ``logger``'s run). Returns ``test/<key>`` for every test result, and ``table`` (the
    printed table) on rank 0."""
    trainer.test(module, datamodule=datamodule)
    ours = dict(module.test_results)
    results: dict[str, Any] = {f"test/{k}": v for k, v in ours.items()}
    if not trainer.is_global_zero:  # under DDP the table and its files are rank 0's
        return results
    rows = {}
    if cfg.get("baseline_static", True):
        rows["Static Model"] = evaluate_static(datamodule, cfg.metrics)
    rows[cfg.get("method_name", "MotionNet")] = ours
    results["table"] = report(cfg, logger, rows, Path(cfg.paths.output_dir))
    return results


def tested_checkpoint(cfg: DictConfig, best: str | None) -> str | None:
    """The checkpoint whose weights the test after training loads, or None for the weights the
    module holds (those of the last epoch after fit, or of ``ckpt_path`` without training).

    ``test_checkpoint``: ``best`` (the best on val/loss, new work) or ``last`` (the release has
    no validation loop and tests the last epoch's model: the paper rows).
    """
    if cfg.get("test_checkpoint", "best") == "last" or not cfg.get("train", True):
        return None
    return best or None


def fit_and_test(
    cfg: DictConfig,
    loggers: list[Any],
    ckpt_path: str | None = None,
    resumed: bool = False,
    weights: str | None = None,
) -> dict[str, Any]:
    """Instantiate data, module, callbacks and trainer; fit (resuming ``ckpt_path``); test;
    report. ``weights``: a checkpoint loaded into the module first (``train=false``).

    Artifacts go to the MLflow logger of ``loggers`` (none without one)."""
    from motionnet_pl.checkpoints.loader import load_weights
    from motionnet_pl.tracking.model import log_mlflow_model
    from motionnet_pl.tracking.runs import (
        ResumedRunLogger,
        log_artifact,
        log_config,
        log_run_metadata,
    )
    from motionnet_pl.training.checkpointing import checkpoint_dirs, current_job_key, write_run_id
    from motionnet_pl.training.resume import run_config

    if cfg.get("seed") is not None:
        L.seed_everything(cfg.seed, workers=True)
    out_dir = Path(cfg.paths.output_dir)

    datamodule = instantiate(cfg.data)
    module = build_module(cfg)
    module.run_config = run_config(cfg)  # written into every checkpoint
    if weights:
        load_weights(module, weights, cfg.get("checkpoint_format", "auto"))
    if module.needs_pair:
        datamodule.pairs = True  # the temporal consistency terms train on pairs
    logger = mlflow_logger(loggers)
    callbacks = build_callbacks(cfg, has_logger=bool(loggers))
    trainer = instantiate(cfg.trainer, callbacks=callbacks, logger=loggers or False)
    # Under DDP every rank runs this function; files, artifacts and the table are rank 0's.
    if logger is not None and trainer.is_global_zero:
        log_config(ResumedRunLogger(logger) if resumed else logger, cfg, out_dir)
    if trainer.is_global_zero:  # for a later ckpt_path=last of this same job
        run_id = logger.run_id if logger is not None else None
        write_run_id(checkpoint_dirs(callbacks), run_id, current_job_key(cfg))

    results: dict[str, Any] = {}
    if cfg.get("train", True):
        trainer.fit(module, datamodule=datamodule, ckpt_path=ckpt_path, weights_only=True)
        results.update({k: float(v) for k, v in trainer.callback_metrics.items()})
    best = getattr(trainer.checkpoint_callback, "best_model_path", "") or None
    if best and logger is not None and trainer.is_global_zero:
        log_artifact(logger, best, "checkpoints")
    if logger is not None:
        log_run_metadata(logger, datamodule, out_dir)

    if cfg.get("test", True):
        ckpt = tested_checkpoint(cfg, best)
        if ckpt:
            state = torch.load(ckpt, map_location="cpu", weights_only=True)["state_dict"]
            module.load_state_dict(state)
        results.update(run_test_and_report(cfg, trainer, module, datamodule, logger))
        if not trainer.is_global_zero:
            return results
    if logger is not None and cfg.get("log_mlflow_model", True):
        shape = (datamodule.num_frames, datamodule.grid.Z, datamodule.grid.H, datamodule.grid.W)
        from motionnet_pl.tracking.retry import retry_locked

        # MLflow's fluent model logging bypasses the logger's retrying client: retried here.
        retry_locked(
            log_mlflow_model,
            logger,
            module.net,
            shape,
            out_dir,
            module.run_config,
            cfg.get("registered_model_name"),
        )
    return results
