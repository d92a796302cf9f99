"""`motionnet-train`: the Hydra training app (fit, then test, then the paper-style table)."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import hydra
import lightning as L
import torch
from hydra.utils import instantiate
from lightning.pytorch.callbacks import LearningRateMonitor
from omegaconf import DictConfig, OmegaConf

from motionnet_pl.utils.config import register_resolvers
from motionnet_pl.utils.errors import friendly_errors, run_hydra_app

log = logging.getLogger(__name__)
register_resolvers()


def _conf_dir() -> str:
    """The configs: ``motionnet_pl/conf`` of an installed wheel, else ``conf/`` of the checkout."""
    packaged = Path(__file__).resolve().parent / "conf"
    if (packaged / "train.yaml").is_file():
        return str(packaged)
    return str(Path(__file__).resolve().parents[2] / "conf")


CONF_DIR = _conf_dir()


def compose_config(config_name: str, *overrides: str) -> DictConfig:
    """The composed ``config_name`` config (``train``, ``eval``) with its hydra node, set as the
    current HydraConfig so ``${hydra:...}`` interpolations (output and sweep dirs) resolve as in
    a real job: for tests, benchmarks and notebooks."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.hydra_config import HydraConfig

    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose(config_name, overrides=list(overrides), return_hydra_config=True)
    HydraConfig.instance().set_config(cfg)
    return cfg


def build_module(cfg: DictConfig):
    """The network and the LightningModule from the model, loss and optim groups."""
    from motionnet_pl.module import MotionNetModule
    from motionnet_pl.schema import validate_config

    validate_config(cfg)  # motionnet-eval's first build: refuse a bad config before any work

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
    from motionnet_pl.schema import ConfigError, validate_config
    from motionnet_pl.utils.config import missing_values
    from motionnet_pl.utils.tracking import check_logger_config, config_tags

    missing = missing_values(cfg) if require_values else []
    if missing:
        raise ConfigError(f"config {missing[0]}: a value is required (give {missing[0]}=...)")
    seed = cfg.get("seed")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int)):
        raise ConfigError(f"config seed={seed!r}: expected an integer or null")
    metric = cfg.get("optimized_metric")
    if metric is not None and not isinstance(metric, str):
        raise ConfigError(f"config optimized_metric={metric!r}: expected a result key or null")
    config_tags(cfg.get("tags"))
    check_logger_config(cfg.get("logger"))
    validate_config(cfg)


def build_loggers(cfg: DictConfig, run_id: str | None = None) -> tuple[list[Any], Any]:
    """``(loggers, the MLflow logger or None)`` of the logger node (``tracking.logger_nodes``).

    The MLflow logger comes first (callbacks upload figures through ``trainer.logger``); its
    store is checked and prepared first (SQLite: a busy timeout, created once under a file
    lock, so the jobs of a multirun can share one); ``run_id`` continues that run (a resumed
    job). Without an MLflow logger, figures, tables and the model stay in the job's folder.
    """
    from motionnet_pl.fault import prepare_tracking_store
    from motionnet_pl.utils.tracking import (
        check_tracking_uri,
        config_tags,
        is_mlflow_logger_class,
        job_tags,
        logger_class,
        logger_nodes,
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
        mlflow = instantiate(node, tags=tags, tracking_uri=uri, run_id=run_id)
        loggers.insert(0, mlflow)
    if mlflow is None:
        log.info("no MLflow logger: figures, tables and the model stay in %s", cfg.paths.output_dir)
    return loggers, mlflow


def print_config(cfg: DictConfig) -> None:
    """The composed config as a tree, at the start of a job (``print_config=false``: off)."""
    from motionnet_pl.utils.config import config_tree
    from motionnet_pl.utils.tracking import is_rank_zero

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


def evaluate_static(datamodule, metrics_cfg: DictConfig) -> dict[str, float]:
    """The Static Model row: zero motion everywhere, on the test split (no classification).

    One process reads the whole split, so the metric must not gather across DDP processes.
    """
    from motionnet_pl.metrics import MotionNetMetrics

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


def report(cfg: DictConfig, logger, rows: dict[str, dict[str, float]], out_dir: Path) -> str:
    """Print the SPEC section 5 table, write it as Markdown/JSON, log it to MLflow."""
    from motionnet_pl.metrics import format_horizon_table, format_table
    from motionnet_pl.utils.tracking import log_artifact, write_table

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


def tested_checkpoint(cfg: DictConfig, best: str | None) -> str | None:
    """The checkpoint whose weights the test after training loads, or None for the weights the
    module holds (those of the last epoch after fit, or of ``ckpt_path`` without training).

    ``test_checkpoint``: ``best`` (the best on val/loss, new work) or ``last`` (the release has
    no validation loop and tests the last epoch's model: the paper rows).
    """
    if cfg.get("test_checkpoint", "best") == "last" or not cfg.get("train", True):
        return None
    return best or None


def train(cfg: DictConfig) -> dict[str, Any]:
    """Validate the config, print it, resolve a resume, open the loggers; then ``fit_and_test``.

    An error after the MLflow run is open marks it FAILED with the error (then propagates).
    The process's ``MLFLOW_TRACKING_URI`` is left as it was (``tracking_env_kept``).
    """
    from motionnet_pl.utils.tracking import tracking_env_kept

    with tracking_env_kept():
        return _train(cfg)


def _train(cfg: DictConfig) -> dict[str, Any]:
    from motionnet_pl.fault import record_failure, resolve_resume

    validate_job_config(cfg)  # before any run is opened or file written
    print_config(cfg)
    if cfg.get("train", True):
        ckpt_path, run_id = resolve_resume(cfg)
        weights = source = None
    else:
        # Nothing to train: ckpt_path holds the weights to test, in a new run that names the
        # run they came from (never written into that run).
        ckpt_path = run_id = None
        weights, source = resolve_resume(cfg)
    loggers, mlflow = build_loggers(cfg, run_id=run_id)
    try:
        if mlflow is not None and source:
            mlflow.experiment.set_tag(mlflow.run_id, "source_run_id", source)
        return fit_and_test(cfg, loggers, ckpt_path, resumed=run_id is not None, weights=weights)
    except Exception as err:
        record_failure(mlflow, err)
        raise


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
    from motionnet_pl.checkpoints import checkpoint_config, load_weights
    from motionnet_pl.fault import ResumedRunLogger, checkpoint_dirs, current_job_key, write_run_id
    from motionnet_pl.utils.tracking import (
        log_artifact,
        log_config,
        log_mlflow_model,
        log_run_metadata,
    )

    if cfg.get("seed") is not None:
        L.seed_everything(cfg.seed, workers=True)
    out_dir = Path(cfg.paths.output_dir)

    datamodule = instantiate(cfg.data)
    module = build_module(cfg)
    module.run_config = checkpoint_config(cfg)  # written into every checkpoint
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
        trainer.test(module, datamodule=datamodule)
        ours = dict(module.test_results)
        results.update({f"test/{k}": v for k, v in ours.items()})
        if not trainer.is_global_zero:
            return results
        rows = {}
        if cfg.get("baseline_static", True):
            rows["Static Model"] = evaluate_static(datamodule, cfg.metrics)
        rows[cfg.get("method_name", "MotionNet")] = ours
        results["table"] = report(cfg, logger, rows, out_dir)
    if logger is not None and cfg.get("log_mlflow_model", True):
        shape = (datamodule.num_frames, datamodule.grid.Z, datamodule.grid.H, datamodule.grid.W)
        log_mlflow_model(logger, module.net, shape, out_dir)
    return results


def optimized_value(results: dict[str, Any], metric: str | None) -> float | None:
    """The value a sweeper optimizes: ``results[metric]``; a key that is not there is an error
    naming the keys there are."""
    from motionnet_pl.schema import ConfigError

    if not metric:
        return None
    if metric not in results:
        keys = sorted(k for k, v in results.items() if isinstance(v, int | float))
        raise ConfigError(
            f"config optimized_metric={metric!r}: not a result of this run; available: "
            + ", ".join(keys)
        )
    return float(results[metric])


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="train")
@friendly_errors
def hydra_main(cfg: DictConfig) -> float | None:
    return optimized_value(train(cfg), cfg.get("optimized_metric"))


def main() -> None:
    """``motionnet-train``: errors about the command line or the config are one line, exit 2."""
    run_hydra_app(hydra_main, "train")


if __name__ == "__main__":
    main()
