"""A multirun as one MLflow parent run with a child per job: checked before it opens, closed
as FAILED when the sweep stops, the best trial tagged, the sweep report written."""

from __future__ import annotations

import atexit
import json
import logging
import os
from pathlib import Path
from typing import Any

from hydra.experimental.callback import Callback as HydraCallback
from omegaconf import DictConfig, OmegaConf

from motionnet_pl.tracking.runs import (
    DEFAULT_TABLE,
    PARENT_RUN_ENV,
    PARENT_RUN_FILE,
    git_commit,
)
from motionnet_pl.tracking.store import check_tracking_uri

log = logging.getLogger(__name__)


def resolved_logger(config: DictConfig) -> dict[str, Any] | None:
    """The job config's MLflow logger node, resolved (None when the sweep logs no MLflow)."""
    from hydra.core.hydra_config import HydraConfig

    from motionnet_pl.tracking.loggers import mlflow_logger_node
    from motionnet_pl.tracking.store import resolve_tracking_uri

    if not HydraConfig.initialized():
        # `${hydra:...}` interpolations (paths.root_dir) need it; the sweeper sets it per job.
        HydraConfig.instance().set_config(config)
    node = mlflow_logger_node(config.get("logger"))
    if node is None:
        return None
    logger = OmegaConf.to_container(node, resolve=True)
    logger["tracking_uri"] = resolve_tracking_uri(logger.get("tracking_uri"))
    return logger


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

    ``report``: build the sweep's table (``tracking.report``) into ``<sweep dir>/report``
    and log it to the parent run when the multirun ends.
    """

    def __init__(self, report: bool = True) -> None:
        self.report = bool(report)
        self.parent_id: str | None = None
        self.tracking_uri: str | None = None

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        from mlflow.tracking import MlflowClient

        logger = resolved_logger(config)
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
                "table": str(config.get("table") or DEFAULT_TABLE),  # as its children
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
            from motionnet_pl.tracking.report import report_sweep

            try:
                report_sweep(client, self.parent_id, Path(str(config.hydra.sweep.dir)) / "report")
            except Exception as err:  # noqa: BLE001 - the jobs ran; say why the report did not
                log.error("sweep report failed: %s", err)
                status = "FAILED"
        client.set_terminated(self.parent_id, status)
