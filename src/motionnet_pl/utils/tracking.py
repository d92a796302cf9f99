"""MLflow: the tracking store, reachability check, artifacts of a run."""

from __future__ import annotations

import json
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from motionnet_pl.utils.config import flatten


class TrackingError(RuntimeError):
    """The MLflow tracking store cannot be used."""


def check_tracking_uri(uri: str, timeout: float = 5.0) -> None:
    """Fail before any training when the tracking store cannot be reached.

    ``sqlite:///path`` needs a writable folder; ``http(s)://`` needs a server that answers.
    """
    if uri.startswith("sqlite:///"):
        path = Path(uri[len("sqlite:///") :])
        path.parent.mkdir(parents=True, exist_ok=True)
        return
    if uri.startswith(("http://", "https://")):
        try:
            with urllib.request.urlopen(uri.rstrip("/") + "/health", timeout=timeout):
                return
        except (urllib.error.URLError, OSError) as err:
            raise TrackingError(
                f"logger.tracking_uri={uri!r} cannot be reached ({err}); start the server "
                "(see README 'Experiment tracking') or point logger.tracking_uri elsewhere"
            ) from None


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
