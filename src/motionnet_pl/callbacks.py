"""Callbacks: BEV figures during training (Lightning) and one MLflow parent run per sweep (Hydra).

``BEVFigureLogger`` (``conf/callbacks/default.yaml: bev_figures``) draws ground truth and
prediction side by side (``motionnet_pl.vis``) for the first clips of validation and test and
uploads them to the job's MLflow run under ``figures/``.

``MLflowSweepCallback`` (``conf/hydra/default.yaml: callbacks``) creates one MLflow parent run
when a multirun starts; every job's run becomes its child (tag ``mlflow.parentRunId``, read by
``motionnet_pl.utils.tracking.job_tags``). When the multirun ends it writes the sweep's
paper-style report (``motionnet_pl.report``) into the sweep folder, logs it to the parent run,
tags the best trial of an Optuna search (``best_trial=true``) and closes the parent run. A sweep
that stops on an error (a launcher that cannot launch) closes it FAILED with the error.
"""

from __future__ import annotations

import atexit
import json
import logging
import os
from pathlib import Path
from typing import Any

import lightning as L
import torch
from hydra.experimental.callback import Callback as HydraCallback
from omegaconf import DictConfig, OmegaConf

from motionnet_pl.utils.tracking import (
    PARENT_RUN_ENV,
    PARENT_RUN_FILE,
    check_tracking_uri,
    git_commit,
    log_figure_artifact,
)

log = logging.getLogger(__name__)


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
        from motionnet_pl.vis import batch_panels, bev_pair_figure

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


def _resolved_logger(config: DictConfig) -> dict[str, Any] | None:
    """The job config's MLflow logger node, resolved (None when the sweep logs no MLflow)."""
    from hydra.core.hydra_config import HydraConfig

    from motionnet_pl.utils.tracking import mlflow_logger_node, resolve_tracking_uri

    if not HydraConfig.initialized():
        # `${hydra:...}` interpolations (paths.root_dir) need it; the sweeper sets it per job.
        HydraConfig.instance().set_config(config)
    node = mlflow_logger_node(config.get("logger"))
    if node is None:
        return None
    logger = OmegaConf.to_container(node, resolve=True)
    logger["tracking_uri"] = resolve_tracking_uri(logger.get("tracking_uri"))
    return logger


def check_sweep(config: DictConfig) -> None:
    """Before the parent run is opened (``utils.errors.check_before_start``): the launcher
    and sweeper import, the sweep's config (its values before the swept keys are set)
    passes ``validate_job_config``, and its MLflow store can be reached."""
    from hydra._internal.utils import _locate  # get_class, without its error log

    from motionnet_pl.schema import ConfigError
    from motionnet_pl.train import validate_job_config

    choices = dict(config.hydra.runtime.choices)
    for group in ("launcher", "sweeper"):
        target = str(config.hydra[group].get("_target_", ""))
        try:
            cls = _locate(target)
        except Exception as err:  # noqa: BLE001 - any import failure: name the plugin
            cause = str(err.__cause__ or err).splitlines()[0]
            raise ConfigError(
                f"hydra/{group}={choices.get(f'hydra/{group}')}: cannot import {target} "
                f"({cause}); install its Hydra plugin"
            ) from None
        if hasattr(cls, "check_config"):  # our Optuna sweeper: its search space
            cls.check_config(config)
    validate_job_config(config, require_values=False)
    logger = _resolved_logger(config)
    if logger is not None:
        check_tracking_uri(logger["tracking_uri"])  # the parent run's store answers


# Parent runs of multiruns still open in this process: fail_open_sweeps closes them on an error.
_OPEN_SWEEPS: dict[str, str] = {}  # parent run id -> tracking URI


def fail_open_sweeps(error: BaseException | str) -> None:
    """Close every open sweep parent run FAILED, with the error as tag ``error``."""
    from mlflow.tracking import MlflowClient

    text = error if isinstance(error, str) else f"{type(error).__name__}: {error}"
    for run_id, uri in list(_OPEN_SWEEPS.items()):
        _OPEN_SWEEPS.pop(run_id, None)
        try:
            client = MlflowClient(tracking_uri=uri)
            client.set_tag(run_id, "error", text[:5000])
            client.set_terminated(run_id, "FAILED")
        except Exception as err:  # noqa: BLE001 - never hide the sweep's own error
            log.warning("could not close the sweep's MLflow run %s: %s", run_id, err)


def _fail_at_exit() -> None:
    if _OPEN_SWEEPS:
        fail_open_sweeps("the multirun stopped before its end (see the console output)")


def tag_best_trial(client: Any, parent_id: str, results_file: Path) -> str | None:
    """Tag the child run of an Optuna search's best trial ``best_trial=true`` and the parent
    with its run id, value and parameters; returns that run id (None without a search)."""
    if not results_file.is_file():
        return None
    best = OmegaConf.to_container(OmegaConf.load(results_file), resolve=True)
    parent = client.get_run(parent_id)
    runs = client.search_runs(
        [parent.info.experiment_id],
        filter_string=(
            f"tags.mlflow.parentRunId = '{parent_id}' and tags.job_num = '{best['best_trial']}'"
        ),
    )
    if not runs:
        log.warning("no child run of trial %s under %s", best["best_trial"], parent_id)
        return None
    run_id = runs[0].info.run_id
    client.set_tag(run_id, "best_trial", "true")
    client.set_tag(parent_id, "best_trial_run_id", run_id)
    client.set_tag(parent_id, "best_value", str(best["best_value"]))
    client.set_tag(parent_id, "best_params", json.dumps(best["best_params"], sort_keys=True))
    return run_id


class MLflowSweepCallback(HydraCallback):
    """One MLflow parent run per multirun; jobs become child runs; a report at the end.

    ``report``: build the sweep's table (``motionnet_pl.report``) into ``<sweep dir>/report``
    and log it to the parent run when the multirun ends.
    """

    def __init__(self, report: bool = True) -> None:
        self.report = bool(report)
        self.parent_id: str | None = None
        self.tracking_uri: str | None = None

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        from mlflow.tracking import MlflowClient

        logger = _resolved_logger(config)
        if logger is None:
            return
        self.tracking_uri = logger["tracking_uri"]
        check_tracking_uri(self.tracking_uri)
        client = MlflowClient(tracking_uri=self.tracking_uri)
        name = logger.get("experiment_name") or "motionnet"
        exp = client.get_experiment_by_name(name)
        exp_id = (
            exp.experiment_id
            if exp is not None
            else client.create_experiment(name, artifact_location=logger.get("artifact_location"))
        )
        sweep_dir = Path(str(config.hydra.sweep.dir))
        choices = dict(config.hydra.runtime.choices)
        parent = client.create_run(
            exp_id,
            run_name=f"{config.get('task_name', 'train')}_multirun",
            tags={
                "sweep": "parent",
                "experiment": str(choices.get("experiment") or "none"),
                "table": str(config.get("table") or "table1"),
                "overrides": " ".join(str(o) for o in config.hydra.overrides.task),
                "sweep_dir": str(sweep_dir),
                "git_commit": git_commit(),
            },
        )
        self.parent_id = parent.info.run_id
        _OPEN_SWEEPS[self.parent_id] = self.tracking_uri
        atexit.register(_fail_at_exit)
        sweep_dir.mkdir(parents=True, exist_ok=True)
        (sweep_dir / PARENT_RUN_FILE).write_text(self.parent_id + "\n")
        # In-process and local launchers inherit the environment; others read the file.
        os.environ[PARENT_RUN_ENV] = self.parent_id
        log.info("MLflow parent run %s in experiment %r", self.parent_id, name)

    def on_job_end(self, config: DictConfig, job_return: Any, **kwargs: Any) -> None:
        """A failed job fails the sweep: Hydra stops there and never calls on_multirun_end."""
        from hydra.core.utils import JobStatus
        from mlflow.tracking import MlflowClient

        parent = os.environ.get(PARENT_RUN_ENV)
        if parent and self.tracking_uri and job_return.status == JobStatus.FAILED:
            MlflowClient(tracking_uri=self.tracking_uri).set_terminated(parent, "FAILED")

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        from mlflow.tracking import MlflowClient

        if self.parent_id is None:
            return
        os.environ.pop(PARENT_RUN_ENV, None)
        client = MlflowClient(tracking_uri=self.tracking_uri)
        _OPEN_SWEEPS.pop(self.parent_id, None)
        status = "FINISHED"
        sweep_dir = Path(str(config.hydra.sweep.dir))
        tag_best_trial(client, self.parent_id, sweep_dir / "optimization_results.yaml")
        if self.report:
            from motionnet_pl.report import report_sweep

            try:
                report_sweep(client, self.parent_id, Path(str(config.hydra.sweep.dir)) / "report")
            except Exception as err:  # noqa: BLE001 - the jobs ran; say why the report did not
                log.error("sweep report failed: %s", err)
                status = "FAILED"
        client.set_terminated(self.parent_id, status)
