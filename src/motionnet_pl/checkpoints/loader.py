"""Checkpoints: the config they carry, and loading their networks and weights.

Our Lightning checkpoints carry the run's resolved config under ``CONFIG_KEY`` as plain data
(``checkpoint_config``: model, data settings, postprocess, metrics, the code version), so that
``load_network`` rebuilds the network a checkpoint was trained with, any backbone included;
the authors' files (``models.official``) hold the release's MotionNet.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

from motionnet_pl.errors import ConfigError, UserError

CONFIG_KEY = "motionnet_config"
# The data settings a network depends on (the rest of ``data`` says where data lives).
DATA_KEYS = (
    "grid",
    "num_frames",
    "frame_spacing",
    "future_steps",
    "ego_compensation",
    "sync",
    "representation",
    "input_voxel_scale",
    "max_points",
)
# Also carried, so that an evaluation sees the run's world: the synthetic world's settings and
# the scene split (the dataset root and cache folders follow from them or are machine paths).
WORLD_KEYS = ("synthetic", "split")


class CheckpointError(UserError, ValueError):
    """A checkpoint that is missing, foreign, or of another architecture."""


def _read(path: Path) -> Any:
    if not path.is_file():
        raise CheckpointError(f"checkpoint not found: {path}")
    if path.stat().st_size == 0:
        raise CheckpointError(f"{path}: an empty file (0 bytes), not a checkpoint")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # noqa: BLE001 - any unpickling refusal or corrupt zip
        raise CheckpointError(
            f"{path}: not a readable weights-only checkpoint ({type(err).__name__}: "
            f"{(str(err).splitlines() or [''])[0][:200]})"
        ) from None


def _open(path: Path, require: str | None = None) -> tuple[str, Any]:
    """``(format, contents)`` of the checkpoint at ``path``: ``official`` (the authors' files,
    ``models.official``) or ``lightning`` (a dict with ``state_dict``); anything else, or
    another format than ``require``, is a ``CheckpointError`` naming what the file holds."""
    from motionnet_pl.checkpoints.official import is_official_checkpoint

    obj = _read(path)
    if require != "lightning" and is_official_checkpoint(obj):
        return "official", obj
    if require == "official":
        raise CheckpointError(
            f"{path}: not an official checkpoint (no 'model_state_dict', nor the MGDA "
            "scripts' 'encoder_state_dict' and 'head_state_dict')"
        )
    if not isinstance(obj, dict) or "state_dict" not in obj:
        keys = list(obj)[:5] if isinstance(obj, dict) else type(obj).__name__
        raise CheckpointError(
            f"{path}: foreign checkpoint: expected a Lightning checkpoint with 'state_dict' "
            f"or an official one with 'model_state_dict', found {keys}"
        )
    return "lightning", obj


def describe_mismatch(expected: dict[str, torch.Tensor], got: dict[str, Any], limit: int = 5):
    """A readable list of missing / unexpected keys and shape differences."""
    missing = [k for k in expected if k not in got]
    unexpected = [k for k in got if k not in expected]
    shapes = [
        f"{k}: checkpoint {tuple(got[k].shape)} vs model {tuple(v.shape)}"
        for k, v in expected.items()
        if k in got and hasattr(got[k], "shape") and tuple(got[k].shape) != tuple(v.shape)
    ]
    parts = []
    for label, items in (("missing", missing), ("unexpected", unexpected), ("shape", shapes)):
        if items:
            more = f" (+{len(items) - limit} more)" if len(items) > limit else ""
            parts.append(f"{len(items)} {label}: {', '.join(items[:limit])}{more}")
    return "; ".join(parts)


def load_weights(module: torch.nn.Module, path: str | Path, fmt: str = "auto") -> str:
    """Load a checkpoint into ``module`` (a MotionNetModule); returns the format used.

    ``fmt``: ``lightning`` (a dict with ``state_dict``), ``official`` (the authors' release,
    a dict with ``model_state_dict``, or from its MGDA scripts ``encoder_state_dict`` and
    ``head_state_dict``) or ``auto``.
    """
    path = Path(path)
    if fmt not in ("auto", "lightning", "official"):
        raise CheckpointError(f"checkpoint_format={fmt!r}: expected auto, lightning or official")
    found, obj = _open(path, require=None if fmt == "auto" else fmt)
    if found == "official":
        from motionnet_pl.checkpoints.official import load_official_checkpoint

        net = load_official_checkpoint(path)
        state = {f"net.{k}": v for k, v in net.state_dict().items()}
    else:
        state = obj["state_dict"]
    fmt = found
    expected = module.state_dict()
    problems = describe_mismatch(expected, state)
    if problems:
        raise CheckpointError(f"{path}: checkpoint of another architecture: {problems}")
    module.load_state_dict(state)
    return fmt


def checkpoint_config(cfg: Any) -> dict[str, Any]:
    """The plain-data config a checkpoint carries: the resolved ``model``, ``postprocess`` and
    ``metrics`` groups, the data settings of ``DATA_KEYS`` and the code version."""
    from omegaconf import OmegaConf

    import motionnet_pl
    from motionnet_pl.tracking.runs import git_commit

    def plain(node: Any) -> Any:
        return OmegaConf.to_container(node, resolve=True) if OmegaConf.is_config(node) else node

    data = cfg.get("data") or {}
    return {
        "model": plain(cfg.get("model")),
        "data": {k: plain(data[k]) for k in DATA_KEYS + WORLD_KEYS if k in data},
        "postprocess": plain(cfg.get("postprocess")),
        "metrics": plain(cfg.get("metrics")),
        "code_version": {"package": motionnet_pl.__version__, "git": git_commit()},
    }


@dataclass
class LoadedNetwork:
    """A network built from a checkpoint: ``net`` (eval mode, CPU), the ``config`` it carried
    (``checkpoint_config``; None for the authors' files and older checkpoints) and ``fmt``
    (``lightning``, ``official`` or ``random``)."""

    net: nn.Module
    config: dict[str, Any] | None
    fmt: str
    source: str = ""  # the file it came from, for messages

    def check_input(self, grid: Any, num_frames: int, what: str) -> None:
        """Refuse input of another grid or frame count than the carried data config's, in one
        ``CheckpointError`` line naming both (``what``: where the input comes from); a network
        without a config (the authors' files, older checkpoints) is checked by its frames."""
        frames = getattr(getattr(self.net, "backbone", None), "num_frames", None)
        if self.config and self.config.get("data"):
            trained = self.clip_settings()
            frames = trained.num_frames
            if trained.grid != grid:
                raise CheckpointError(
                    f"{what} is on the grid {_grid_text(grid)}; the checkpoint {self.source} "
                    f"was trained on {_grid_text(trained.grid)}: use data of its grid"
                )
        if frames is not None and frames != num_frames:
            raise CheckpointError(
                f"{what} has {num_frames} input frames; the checkpoint {self.source} takes {frames}"
            )

    def clip_settings(self, **overrides: Any):
        """The ``ClipSettings`` of the data config carried (grid, frames, spacing, ...; the
        defaults where none is carried), then ``overrides``."""
        from motionnet_pl.data.clips import ClipSettings

        return ClipSettings.from_config((self.config or {}).get("data"), **overrides)

    def jitter(self):
        """The ``JitterSettings`` of the ``postprocess`` carried (the defaults where none is)."""
        from motionnet_pl.models.postprocess import JitterSettings

        return JitterSettings.from_config((self.config or {}).get("postprocess"))


def read_checkpoint(path: str | Path) -> Any:
    """A checkpoint file read with ``weights_only=True``; ``CheckpointError`` if it cannot be."""
    return _read(Path(path))


def load_network(path: str | Path | None, model_cfg: Any | None = None) -> LoadedNetwork:
    """The network ``path`` was trained with, its weights loaded (``path`` None: the release's
    architecture, randomly initialised).

    Lightning checkpoints are rebuilt from the model config they carry (any backbone in
    ``conf/model``, a plugin's included); ``model_cfg`` (a ``_target_`` mapping) wins over it,
    and is the way to load an older checkpoint without one. The authors' files give the
    release's MotionNet. Raises ``CheckpointError`` naming what the file holds when the
    weights do not fit the network.
    """
    from motionnet_pl.checkpoints.official import (
        build_official_architecture,
        load_official_checkpoint,
    )

    if path is None:
        return LoadedNetwork(build_official_architecture().eval(), None, "random", "(random init)")
    path = Path(path)
    fmt, obj = _open(path)
    if fmt == "official":
        return LoadedNetwork(load_official_checkpoint(path), None, "official", str(path))
    carried = obj.get(CONFIG_KEY)
    state = {k[len("net.") :]: v for k, v in obj["state_dict"].items() if k.startswith("net.")}
    if model_cfg is None and carried is not None:
        model_cfg = carried.get("model")
    if model_cfg is None:
        net, what = build_official_architecture(), "the release's MotionNet"
    else:
        net, what = build_network(model_cfg, path), _target_name(model_cfg)
    problems = describe_mismatch(net.state_dict(), state)
    if problems:
        hint = (
            ""
            if carried is not None or model_cfg is not None
            else (
                " (the file holds no config, an older checkpoint: give the model it was "
                "trained with, motionnet-eval model=... or load_network(path, model_cfg))"
            )
        )
        raise CheckpointError(f"{path}: its weights do not fit {what}: {problems}{hint}")
    net.load_state_dict(state)
    return LoadedNetwork(net.eval(), carried, "lightning", str(path))


def build_network(model_cfg: Any, path: str | Path | None = None) -> nn.Module:
    """The network of a model config (a ``_target_`` mapping); a target that cannot be
    imported or built (a plugin backbone whose package is not installed here) is a
    ``CheckpointError`` naming it and the checkpoint ``path`` whose config it is."""
    from hydra.utils import instantiate

    try:
        return instantiate(model_cfg)
    except Exception as err:  # noqa: BLE001 - import or constructor errors of the target
        cause = err.__cause__ or err
        first = (str(cause).splitlines() or [""])[0][:200]
        where = f"{path}: its network " if path is not None else "the network "
        raise CheckpointError(
            f"{where}{_target_name(model_cfg)} cannot be built here "
            f"({type(cause).__name__}: {first}); install the package that provides it"
        ) from None


def describe_checkpoint(obj: Any) -> str:
    """What a checkpoint (``read_checkpoint``'s contents) holds, in words: its model and grid
    (from the config it carries), or that it carries none."""
    from motionnet_pl.checkpoints.official import is_official_checkpoint

    if is_official_checkpoint(obj):
        return "the authors' release MotionNet (no config)"
    carried = obj.get(CONFIG_KEY) if isinstance(obj, dict) else None
    if not carried:
        return "no config (an older checkpoint)"
    grid = (carried.get("data") or {}).get("grid") or {}
    crop = f", trained on x {grid.get('x_range')} y {grid.get('y_range')} m" if grid else ""
    return f"{_target_name(carried.get('model') or {})}{crop}"


def check_fits(path: str | Path, model_cfg: Any, fmt: str = "auto") -> None:
    """Refuse, before a run or data is built, a checkpoint whose weights do not fit the network
    of ``model_cfg``: one ``CheckpointError`` line saying what the file holds
    (``describe_checkpoint``, the model keys where its config differs) and what was asked."""
    from motionnet_pl.checkpoints.official import load_official_checkpoint

    path = Path(path)
    found, obj = _open(path, require=None if fmt == "auto" else fmt)
    if found == "official":
        state = load_official_checkpoint(path).state_dict()
    else:
        state = {k[len("net.") :]: v for k, v in obj["state_dict"].items() if k.startswith("net.")}
    problems = describe_mismatch(build_network(model_cfg, path).state_dict(), state)
    if not problems:
        return
    carried = (obj.get(CONFIG_KEY) or {}).get("model") if found == "lightning" else None
    diffs = _differences(carried, model_cfg) if carried else ""
    raise CheckpointError(
        f"{path}: a checkpoint of another architecture: it holds {describe_checkpoint(obj)}; "
        f"the config asks for {_target_name(model_cfg)}{diffs}: {problems}"
    )


def _differences(held: Any, asked: Any, limit: int = 3) -> str:
    from omegaconf import OmegaConf

    def flat(node: Any, prefix: str = "model") -> dict[str, Any]:
        if OmegaConf.is_config(node):
            node = OmegaConf.to_container(node, resolve=True)
        if not isinstance(node, dict):
            return {prefix: node}
        return {k: v for key, sub in node.items() for k, v in flat(sub, f"{prefix}.{key}").items()}

    a, b = flat(held), flat(asked)
    keys = [k for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
    items = [f"{k}={b.get(k)} (the file's: {a.get(k)})" for k in keys[:limit]]
    return f" ({', '.join(items)})" if items else ""


def _grid_text(grid: Any) -> str:
    return (
        f"x {list(grid.x_range)} y {list(grid.y_range)} z {list(grid.z_range)} m at "
        f"{list(grid.voxel_size)} m ({grid.H} x {grid.W} x {grid.Z} cells)"
    )


def _target_name(model_cfg: Any) -> str:
    target = model_cfg.get("_target_", "?") if hasattr(model_cfg, "get") else "?"
    backbone = model_cfg.get("backbone") if hasattr(model_cfg, "get") else None
    inner = backbone.get("_target_") if hasattr(backbone, "get") else None
    return f"{target}" + (f" with backbone {inner}" if inner else "")


def apply_checkpoint_config(cfg: Any, path: str | Path, overrides: list[str]) -> bool:
    """Set ``cfg``'s model, data settings, postprocess and metrics to those the checkpoint at
    ``path`` carries (``checkpoint_config``), so that ``motionnet-eval ckpt_path=X`` tests X as
    its run was built. What ``overrides`` (the command line) sets itself wins, except the data
    settings the network was trained on (``DATA_KEYS``): another value there is refused by
    name. Returns False (``cfg`` unchanged) for a file without a config (the authors' files,
    older checkpoints).
    """
    from omegaconf import OmegaConf

    obj = read_checkpoint(path)
    carried = obj.get(CONFIG_KEY) if isinstance(obj, dict) else None
    if not carried:
        return False
    given = {o.lstrip("+~").split("=", 1)[0] for o in overrides}

    def overridden(key: str) -> bool:
        return any(g == key or g.startswith(key + ".") or g.startswith(key + "/") for g in given)

    for key, value in (carried.get("data") or {}).items():
        if not overridden(f"data.{key}"):
            cfg.data[key] = value
            continue
        asked = cfg.data.get(key)
        asked = OmegaConf.to_container(asked, resolve=True) if OmegaConf.is_config(asked) else asked
        if key in DATA_KEYS and asked != value:
            raise ConfigError(
                f"config data.{key}={asked}: the checkpoint {path} was trained with "
                f"data.{key}={value}; leave it out to evaluate with the checkpoint's"
            )
    for group in ("model", "postprocess", "metrics"):
        if carried.get(group) is None or overridden(group):
            continue
        cfg[group] = carried[group]
    return True
