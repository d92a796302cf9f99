"""One job's MLflow run: tags, config, metadata, tables and figures as artifacts; a resumed
run's logging; a failure recorded in the run it belongs to."""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from motionnet_pl.config.tree import flatten
from motionnet_pl.errors import ConfigError

log = logging.getLogger(__name__)


def record_failure(logger: Any, err: BaseException) -> None:
    """Mark the logger's MLflow run FAILED with the error as tag ``error`` (best effort: the
    original error is what the user must see)."""
    if logger is None or not hasattr(logger, "experiment"):
        return
    try:
        client, run_id = logger.experiment, logger.run_id
        text = f"{type(err).__name__}: {err}"
        client.set_tag(run_id, "error", text[:5000])
        client.set_terminated(run_id, "FAILED")
    except Exception as e:  # noqa: BLE001 - never hide the job's own error
        log.warning("could not record the failure in MLflow: %s", e)


def record_kill(logger: Any, tags: dict[str, str]) -> None:
    """Mark the logger's MLflow run KILLED, with ``tags`` (the signal and what was kept; best
    effort, as ``record_failure``)."""
    if logger is None or not hasattr(logger, "experiment"):
        return
    try:
        client, run_id = logger.experiment, logger.run_id
        for key, value in tags.items():
            client.set_tag(run_id, key, value)
        client.set_terminated(run_id, "KILLED")
    except Exception as e:  # noqa: BLE001 - the stop must go on
        log.warning("could not record the stop in MLflow: %s", e)


def log_params_resumed(logger: Any, params: dict[str, Any]) -> None:
    """On a resumed run, log only params the run lacks (MLflow refuses changed values); those
    that changed (``ckpt_path``, output folder, ...) are kept as ``resumed.<key>`` tags."""
    client, run_id = logger.experiment, logger.run_id
    have = client.get_run(run_id).data.params
    new = {k: v for k, v in params.items() if k not in have}
    if new:
        logger.log_hyperparams(new)
    for k, v in params.items():
        if k in have and have[k] != str(v):
            client.set_tag(run_id, f"resumed.{k}"[:250], str(v)[:5000])


class ResumedRunLogger:
    """A view of an MLflow logger on a resumed run: ``log_hyperparams`` goes through
    ``log_params_resumed``; everything else is the logger's."""

    def __init__(self, logger: Any) -> None:
        self._logger = logger

    def log_hyperparams(self, params: dict[str, Any]) -> None:
        log_params_resumed(self._logger, params)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._logger, name)


def config_tags(tags: Any) -> dict[str, str]:
    """The top-level ``tags`` list as MLflow tags: ``name`` -> ``name=true``,
    ``name:value`` -> ``name=value``."""
    if tags is None:
        return {}
    if isinstance(tags, str) or not all(isinstance(t, str | int | float) for t in tags):
        raise ConfigError(f"config tags={tags!r}: expected a list of `name` or `name:value`")
    out: dict[str, str] = {}
    for tag in map(str, tags):
        name, _, value = tag.partition(":")
        if not name.strip():
            raise ConfigError(f"config tags: {tag!r} has no name; expected `name` or `name:value`")
        out[name.strip()] = value.strip() if value.strip() else "true"
    return out


def log_config(logger: Any, cfg: DictConfig, out_dir: Path) -> None:
    """Flattened resolved config as params, and the resolved YAML as an artifact."""
    params = {k: ("" if v is None else v) for k, v in flatten(cfg).items()}
    logger.log_hyperparams(params)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "config_resolved.yaml"
    path.write_text(OmegaConf.to_yaml(cfg, resolve=True))
    log_artifact(logger, path)


def log_artifact(logger: Any, path: str | Path, artifact_path: str | None = None) -> None:
    """Upload a file to the logger's MLflow run (no-op without an MLflow logger)."""
    run_id = getattr(logger, "run_id", None)
    if run_id is None or not Path(path).exists():
        return
    logger.experiment.log_artifact(run_id, str(path), artifact_path)


def write_table(results: dict[str, dict[str, float]], table_md: str, out_dir: Path) -> list[Path]:
    """Write the evaluation table as Markdown and JSON; returns the two paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    md = out_dir / "eval_table.md"
    js = out_dir / "eval_table.json"
    md.write_text(table_md + "\n")
    js.write_text(json.dumps(results, indent=2, sort_keys=True) + "\n")
    return [md, js]


# ------------------------------------------------------------------ run structure and metadata
PARENT_RUN_ENV = "MOTIONNET_MLFLOW_PARENT_RUN_ID"


PARENT_RUN_FILE = "mlflow_parent_run_id.txt"  # in the sweep folder, for launchers in other hosts


DEFAULT_TABLE = "none"  # the paper table a run belongs to unless the config sets `table`


def is_rank_zero() -> bool:
    """True on the process that logs (global rank 0; single-process runs too)."""
    from lightning.fabric.utilities.rank_zero import rank_zero_only

    return getattr(rank_zero_only, "rank", 0) == 0


def git_commit(cwd: str | Path | None = None) -> str:
    """``git rev-parse HEAD`` of the checkout holding this package, or ``unknown``."""
    import subprocess

    where = Path(cwd) if cwd is not None else Path(__file__).resolve().parent
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=where,
            capture_output=True,
            text=True,
            timeout=10,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    commit = out.stdout.strip()
    return commit if out.returncode == 0 and commit else "unknown"


def _hydra_config() -> Any | None:
    from hydra.core.hydra_config import HydraConfig

    return HydraConfig.get() if HydraConfig.initialized() else None


def job_overrides() -> list[str]:
    """The command-line overrides of this Hydra job (``hydra.overrides.task``), [] outside Hydra."""
    hc = _hydra_config()
    return [] if hc is None else [str(o) for o in hc.overrides.task]


def row_name(overrides: list[str], method_name: str) -> str:
    """A table row named by a job's overrides (``experiment=`` left out: it names the table)."""
    kept = [o for o in overrides if not o.lstrip("+~").startswith("experiment=")]
    return " ".join(kept) if kept else method_name


def parent_run_id() -> str | None:
    """The MLflow parent run of the multirun this job belongs to (see ``MLflowSweepCallback``)."""
    if os.environ.get(PARENT_RUN_ENV):
        return os.environ[PARENT_RUN_ENV]
    hc = _hydra_config()
    if hc is None or str(hc.mode) != "RunMode.MULTIRUN":
        return None
    path = Path(str(hc.sweep.dir)) / PARENT_RUN_FILE
    if not path.is_file():
        return None
    return path.read_text().strip() or None


def job_tags(cfg: DictConfig) -> dict[str, str]:
    """Tags of a job's run: experiment, table, row, git commit, overrides, sweep parent."""
    hc = _hydra_config()
    choices = {} if hc is None else dict(hc.runtime.choices)
    overrides = job_overrides()
    method = str(cfg.get("method_name") or "MotionNet")
    tags = {
        "experiment": str(choices.get("experiment") or "none"),
        "table": str(cfg.get("table") or DEFAULT_TABLE),
        "row": str(cfg.get("row") or row_name(overrides, method)),
        "method_name": method,
        "git_commit": git_commit(),
        "overrides": " ".join(overrides),
    }
    parent = parent_run_id()
    if parent:
        tags["mlflow.parentRunId"] = parent
        if hc is not None and str(hc.mode) == "RunMode.MULTIRUN":
            tags["job_num"] = str(hc.job.num)
    return tags


def data_fingerprint(datamodule: Any) -> str:
    """The cache manifest's ``fingerprint`` of a datamodule (``unknown`` without a cache)."""
    from motionnet_pl.data.cache_index import load_cache

    cache_dir = getattr(datamodule, "cache_dir", None)
    try:
        return str(load_cache(cache_dir)["fingerprint"]) if cache_dir else "unknown"
    except Exception:  # noqa: BLE001 - a tag is informative; never fail a run over it
        return "unknown"


def log_run_metadata(logger: Any, datamodule: Any, out_dir: Path) -> None:
    """Tag the data fingerprint and log the job's overrides (YAML list) as an artifact."""
    run_id = getattr(logger, "run_id", None)
    if run_id is None or not is_rank_zero():
        return
    logger.experiment.set_tag(run_id, "data_fingerprint", data_fingerprint(datamodule))
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "overrides.yaml"
    path.write_text(OmegaConf.to_yaml(OmegaConf.create(job_overrides())))
    log_artifact(logger, path)


def log_figure_artifact(logger: Any, fig: Any, path: Path, artifact_path: str = "figures") -> None:
    """Save a matplotlib figure as PNG and upload it to the run (rank zero only)."""
    if not is_rank_zero():
        return
    from motionnet_pl.vis.bev import save_figure

    log_artifact(logger, save_figure(fig, path), artifact_path)
