"""Loading weights into a MotionNetModule: our Lightning checkpoints or the authors' release."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch


class CheckpointError(ValueError):
    """A checkpoint that is missing, foreign, or of another architecture."""


def _read(path: Path) -> Any:
    if not path.is_file():
        raise CheckpointError(f"checkpoint not found: {path}")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # noqa: BLE001 - any unpickling refusal or corrupt zip
        raise CheckpointError(
            f"{path}: not a readable weights-only checkpoint ({type(err).__name__}: "
            f"{str(err).splitlines()[0][:200]})"
        ) from None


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
    if fmt in ("auto", "official"):
        from motionnet_pl.models.official import MGDA_KEYS, STATE_DICT_KEY

        obj = _read(path)
        if isinstance(obj, dict) and (STATE_DICT_KEY in obj or all(k in obj for k in MGDA_KEYS)):
            fmt = "official"
        elif fmt == "official":
            raise CheckpointError(
                f"{path}: not an official checkpoint (no 'model_state_dict', nor the MGDA "
                "scripts' 'encoder_state_dict' and 'head_state_dict')"
            )
    else:
        obj = _read(path)
    if fmt == "official":
        from motionnet_pl.models.official import load_official_checkpoint

        net = load_official_checkpoint(path)
        state = {f"net.{k}": v for k, v in net.state_dict().items()}
    else:
        if not isinstance(obj, dict) or "state_dict" not in obj:
            keys = list(obj)[:5] if isinstance(obj, dict) else type(obj).__name__
            raise CheckpointError(
                f"{path}: foreign checkpoint: expected a Lightning checkpoint with 'state_dict' "
                f"or an official one with 'model_state_dict', found {keys}"
            )
        state = obj["state_dict"]
        fmt = "lightning"
    expected = module.state_dict()
    problems = describe_mismatch(expected, state)
    if problems:
        raise CheckpointError(f"{path}: checkpoint of another architecture: {problems}")
    module.load_state_dict(state)
    return fmt
