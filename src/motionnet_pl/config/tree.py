"""Reading a composed config: flattened keys, missing values, the tree printed at a job's start."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from omegaconf import DictConfig, ListConfig, OmegaConf


def flatten(cfg: DictConfig | Mapping | Any, prefix: str = "", sep: str = ".") -> dict[str, Any]:
    """Flatten a resolved config into ``{"model.backbone.in_channels": 13, ...}``."""
    if isinstance(cfg, DictConfig | ListConfig):
        cfg = OmegaConf.to_container(cfg, resolve=True)
    out: dict[str, Any] = {}
    if isinstance(cfg, Mapping):
        items = cfg.items()
    elif isinstance(cfg, list | tuple) and any(isinstance(v, Mapping | list) for v in cfg):
        items = ((str(i), v) for i, v in enumerate(cfg))
    else:
        return {prefix.rstrip(sep): cfg}
    for key, value in items:
        name = f"{prefix}{key}"
        if (
            isinstance(value, Mapping | list | tuple)
            and value
            and (isinstance(value, Mapping) or any(isinstance(v, Mapping | list) for v in value))
        ):
            out.update(flatten(value, f"{name}{sep}", sep))
        else:
            out[name] = value
    return out


def missing_values(cfg: DictConfig) -> list[str]:
    """Paths of the mandatory values (``???``) the config leaves unset (the hydra node aside;
    nothing is resolved)."""
    found: list[str] = []

    def walk(node: Any, path: str) -> None:
        if isinstance(node, Mapping):
            for key, value in node.items():
                if not (path == "" and key == "hydra"):
                    walk(value, f"{path}{key}.")
        elif isinstance(node, list):
            for i, value in enumerate(node):
                walk(value, f"{path}{i}.")
        elif node == "???":
            found.append(path.rstrip("."))

    walk(OmegaConf.to_container(cfg, resolve=False, throw_on_missing=False), "")
    return sorted(found)


# Groups first, in the order data flows through the platform; the remaining keys after them.
TREE_ORDER = (
    *("data", "model", "loss", "optim", "speed", "trainer", "postprocess", "metrics"),
    *("callbacks", "logger", "paths"),
)


def config_tree(cfg: DictConfig, resolve: bool = True) -> str:
    """The config (without its hydra node) as an indented tree, one group per branch:

    ```
    config
    ├── data
    │   ├── batch_size: 1
    ...
    ```
    """
    job = OmegaConf.masked_copy(cfg, [k for k in cfg if k != "hydra"])
    container = OmegaConf.to_container(job, resolve=resolve)
    keys = [k for k in TREE_ORDER if k in container] + [k for k in container if k not in TREE_ORDER]
    lines = ["config"]

    def walk(node: Any, prefix: str, items: list[tuple[str, Any]]) -> None:
        for i, (key, value) in enumerate(items):
            last = i == len(items) - 1
            branch, indent = ("└── ", "    ") if last else ("├── ", "│   ")
            if isinstance(value, Mapping) and value:
                lines.append(f"{prefix}{branch}{key}")
                walk(value, prefix + indent, list(value.items()))
            else:
                lines.append(f"{prefix}{branch}{key}: {value}")

    walk(container, "", [(k, container[k]) for k in keys])
    return "\n".join(lines)
