"""The logger group: which nodes are loggers, their classes, the MLflow one, checked before use."""

from __future__ import annotations

from typing import Any

from omegaconf import DictConfig, OmegaConf

from motionnet_pl.errors import ConfigError
from motionnet_pl.tracking.store import resolve_tracking_uri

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
