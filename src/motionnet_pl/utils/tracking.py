"""MLflow: the tracking store, reachability check, artifacts of a run."""

from __future__ import annotations

import contextlib
import json
import os
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf

from motionnet_pl.utils.config import flatten


class TrackingError(RuntimeError):
    """The MLflow tracking store cannot be used."""


TRACKING_URI_ENV = "MLFLOW_TRACKING_URI"
# Settings of the MLflow logger that experiment and row files set on the logger node; without
# an MLflow logger (logger=csv) they have nothing to apply to and are left unused.
MLFLOW_SETTINGS = ("experiment_name", "run_name", "tags", "tracking_uri", "artifact_location")


def logger_nodes(logger_cfg: Any) -> dict[str, Any]:
    """The loggers of the ``logger`` node, name -> node (``_target_`` and arguments).

    The node may be one logger (``logger=mlflow``: named ``logger``), a template-style mapping
    of named loggers (``logger=csv``: ``{csv: {...}}``), or both: one logger whose entries that
    are themselves loggers are more loggers (``logger=many_loggers``). Any other entry of a
    node without ``_target_`` is refused, so a mistyped logger cannot turn logging off.
    """
    from motionnet_pl.schema import ConfigError

    if not logger_cfg:
        return {}
    if not isinstance(logger_cfg, DictConfig | dict):
        raise ConfigError(f"config logger={logger_cfg!r}: expected a mapping, or null for none")
    children = {
        str(k): v
        for k, v in logger_cfg.items()
        if isinstance(v, DictConfig | dict) and "_target_" in v
    }
    if "_target_" in logger_cfg:
        # Resolved here: the copy has no root for interpolations (`${task_name}`) to resolve in.
        own = {
            k: OmegaConf.to_container(v, resolve=True) if isinstance(v, DictConfig) else v
            for k, v in logger_cfg.items()
            if k not in children
        }
        return {"logger": OmegaConf.create(own), **children}
    for key, value in logger_cfg.items():
        if key not in children and key not in MLFLOW_SETTINGS:
            raise ConfigError(
                f"config logger.{key}: not a logger (a mapping with _target_); got {value!r}"
            )
    return children


def logger_class(path: str, node: Any) -> type:
    """The class a logger node builds, imported; a missing package is named."""
    from hydra.utils import get_class

    from motionnet_pl.schema import ConfigError

    target = str(node.get("_target_", ""))
    try:
        return get_class(target)
    except Exception as err:  # noqa: BLE001 - any import failure: name the node and the cause
        cause = err.__cause__ or err
        raise ConfigError(
            f"config {path}._target_={target}: cannot be imported ({cause})"
        ) from None


def is_mlflow_logger_class(cls: type) -> bool:
    from lightning.pytorch.loggers import MLFlowLogger

    return isinstance(cls, type) and issubclass(cls, MLFlowLogger)


def check_logger_config(logger_cfg: Any) -> None:
    """Every logger node names an importable logger class (tensorboard installed, ...); the
    MLflow logger has a tracking URI (its own or the environment's)."""
    from lightning.pytorch.loggers import TensorBoardLogger

    for name, node in logger_nodes(logger_cfg).items():
        path = "logger" if name == "logger" else f"logger.{name}"
        cls = logger_class(path, node)
        if isinstance(cls, type) and issubclass(cls, TensorBoardLogger):
            _require_tensorboard(path)
        if is_mlflow_logger_class(cls):
            resolve_tracking_uri(node.get("tracking_uri"))


def _require_tensorboard(path: str) -> None:
    import importlib.util

    from motionnet_pl.schema import ConfigError

    if not any(importlib.util.find_spec(m) for m in ("tensorboard", "tensorboardX")):
        raise ConfigError(
            f"config {path}: TensorBoard logging needs the tensorboard package "
            "(pip install tensorboard, or the `tensorboard` extra)"
        )


def mlflow_logger_node(logger_cfg: Any) -> Any | None:
    """The MLflow logger's node of the ``logger`` node, or None when it has none."""
    for name, node in logger_nodes(logger_cfg).items():
        if is_mlflow_logger_class(logger_class(name, node)):
            return node
    return None


@contextlib.contextmanager
def tracking_env_kept() -> Iterator[None]:
    """Restore ``MLFLOW_TRACKING_URI`` as it was on leaving the block: Lightning's MLFlowLogger
    sets it for the whole process (``mlflow.set_tracking_uri``), which would send a later run
    in the same process (a notebook, a test session) and the apps it starts to this store."""
    before = os.environ.get(TRACKING_URI_ENV)
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(TRACKING_URI_ENV, None)
        else:
            os.environ[TRACKING_URI_ENV] = before


def resolve_tracking_uri(uri: str | None) -> str:
    """``logger.tracking_uri``, or ``MLFLOW_TRACKING_URI`` when the config gives none."""
    from motionnet_pl.schema import ConfigError

    if uri:
        return str(uri)
    if os.environ.get(TRACKING_URI_ENV):
        return os.environ[TRACKING_URI_ENV]
    raise ConfigError(
        f"config logger.tracking_uri=null and {TRACKING_URI_ENV} is not set: give a tracking "
        "URI (e.g. sqlite:///runs/mlflow.db) or drop the MLflow logger (logger=csv, ~logger)"
    )


def _uri_source(uri: str) -> str:
    """How a tracking URI was given, for error messages."""
    if os.environ.get(TRACKING_URI_ENV) == uri:
        return f"{TRACKING_URI_ENV}={uri!r} (environment)"
    return f"logger.tracking_uri={uri!r}"


def config_tags(tags: Any) -> dict[str, str]:
    """The top-level ``tags`` list as MLflow tags: ``name`` -> ``name=true``,
    ``name:value`` -> ``name=value``."""
    from motionnet_pl.schema import ConfigError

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
                f"{_uri_source(uri)} cannot be reached ({err}); start the server "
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
    from motionnet_pl.data.preprocess import load_cache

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
    from motionnet_pl.vis import save_figure

    log_artifact(logger, save_figure(fig, path), artifact_path)


# ---------------------------------------------------------------------- the model as MLflow model
class PackedMotionNet(torch.nn.Module):
    """A network whose output is one tensor, for MLflow (pyfunc, ``mlflow models serve``).

    ``forward(bev [B, T, Z, H, W]) -> [B, 2 * S + 5 + 2, H, W]``: channels ``0 .. 2S-1`` are the
    relative offsets ``disp [B, S, 2, H, W]`` flattened (step-major, then x, y; metres),
    then the 5 class logits, then the 2 state logits. ``unpack`` splits it back.
    """

    def __init__(self, net: torch.nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, bev: torch.Tensor) -> torch.Tensor:
        out = self.net(bev)
        return torch.cat([out.disp.flatten(1, 2), out.cls, out.state], dim=1)

    @staticmethod
    def unpack(packed: torch.Tensor, num_classes: int = 5, num_states: int = 2):
        """``MotionNetOutput`` from a packed output ``[B, 2 * S + 7, H, W]``."""
        from motionnet_pl.models.output import MotionNetOutput

        b, c, h, w = packed.shape
        steps2 = c - num_classes - num_states
        if steps2 <= 0 or steps2 % 2:
            raise ValueError(f"packed output has {c} channels; expected 2 * steps + 7")
        disp = packed[:, :steps2].reshape(b, steps2 // 2, 2, h, w)
        cls = packed[:, steps2 : steps2 + num_classes]
        return MotionNetOutput(disp=disp, cls=cls, state=packed[:, steps2 + num_classes :])


def log_mlflow_model(
    logger: Any, net: torch.nn.Module, input_shape: tuple[int, int, int, int], out_dir: Path
) -> str | None:
    """Log ``net`` as an MLflow model (artifact ``model``) with a signature; returns its URI.

    ``input_shape`` is ``(T, Z, H, W)`` of one clip; the example input is one empty BEV of that
    shape. Saved as ``pt2`` (``torch.export``: no pickle), loadable with
    ``mlflow.pytorch.load_model("runs:/<run id>/model")`` (a module returning the packed
    tensor of ``PackedMotionNet``) and with ``mlflow.pyfunc.load_model``.
    """
    run_id = getattr(logger, "run_id", None)
    if run_id is None or not is_rank_zero():
        return None
    import shutil

    import mlflow
    import mlflow.pytorch
    import numpy as np
    from mlflow.models import infer_signature

    packed = PackedMotionNet(net).eval()
    param = next(net.parameters(), None)
    example = torch.zeros((1, *input_shape), device=None if param is None else param.device)
    with torch.no_grad():
        output = packed(example)
    signature = infer_signature(example.cpu().numpy(), output.cpu().numpy())
    path = out_dir / "mlflow_model"
    shutil.rmtree(path, ignore_errors=True)
    # Explicit requirements: MLflow's inference of them loads the model in a subprocess (slow).
    mlflow.pytorch.save_model(
        packed,
        str(path),
        signature=signature,
        input_example=np.zeros((1, *input_shape), dtype=np.float32),
        pip_requirements=[f"torch=={torch.__version__.split('+')[0]}", "motionnet-pl"],
        serialization_format="pt2",
    )
    logger.experiment.log_artifacts(run_id, str(path), "model")
    return f"runs:/{run_id}/model"
