"""Checkpoints in the format of the authors' release (pxiangwu/MotionNet).

Such a file is a dict whose ``model_state_dict`` holds the weights of their ``MotionNet`` wrapped in
``DataParallel``, so every key starts with ``module.``. Their module names are:

- ``stpn.conv_pre_{1,2}`` / ``stpn.bn_pre_{1,2}``: the per-frame stem;
- ``stpn.conv{n}_{j}`` / ``stpn.bn{n}_{j}``: conv ``j`` of pyramid level ``n``, encoder levels
  ``n = 1..4`` then decoder levels ``n = 5..8``;
- ``stpn.conv3d_{n}.conv3d`` / ``stpn.conv3d_{n}.bn3d``: the temporal conv of encoder level ``n``;
- ``cell_classify``, ``state_classify``, ``motion_pred``: heads with ``conv1`` (3x3), ``bn1`` and
  ``conv2`` (1x1).

The release's MGDA scripts save the network in two parts instead: ``encoder_state_dict`` (their
``FeatEncoder``: the ``stpn.*`` keys) and ``head_state_dict`` (their ``MotionNetMGDA``: the
three heads), both under ``DataParallel`` with the same ``module.*`` names; such a file loads
as the union of the two.

Parameter and buffer names below a module (``weight``, ``bias``, ``running_mean``, ...) are the
same as ours, so the mapping is between module paths only, built level by level.
"""

from __future__ import annotations

import pickle
from collections import OrderedDict
from pathlib import Path

import torch
from torch import nn

from motionnet_pl.errors import UserError
from motionnet_pl.models.backbones.stpn import STPN
from motionnet_pl.models.heads import MotionNetHeads
from motionnet_pl.models.motionnet import MotionNet

DATA_PARALLEL_PREFIX = "module."
STATE_DICT_KEY = "model_state_dict"
MGDA_KEYS = ("encoder_state_dict", "head_state_dict")  # the release's MGDA scripts

# Our head attribute -> the release's head module.
_HEAD_NAMES = {"cls": "cell_classify", "state": "state_classify", "motion": "motion_pred"}
# Buffers that PyTorch releases before 0.4.1 did not write; harmless to leave at their default.
_OPTIONAL_LEAVES = ("num_batches_tracked",)
_SHOW = 5


class OfficialCheckpointError(UserError, ValueError):
    """A checkpoint file that is not a loadable checkpoint of the authors' MotionNet."""


def is_official_checkpoint(obj: object) -> bool:
    """Whether a loaded checkpoint dict has the layout of the release's files (its single-model
    ``model_state_dict`` or its MGDA scripts' two parts)."""
    return isinstance(obj, dict) and (STATE_DICT_KEY in obj or all(k in obj for k in MGDA_KEYS))


def build_official_architecture(
    in_channels: int = 13, num_classes: int = 5, num_states: int = 2, future_steps: int = 20
) -> MotionNet:
    """Our network with the layout of the release's ``MotionNet`` (SPEC section 3, 5 frames)."""
    return MotionNet(
        STPN(in_channels=in_channels, num_frames=5, temporal_kernels=(3, 3, 0, 0)),
        MotionNetHeads(num_classes=num_classes, num_states=num_states, future_steps=future_steps),
    )


def official_module_names(model: MotionNet) -> dict[str, str]:
    """Map each of ``model``'s conv/bn module paths to the release's (without ``module.``)."""
    backbone, heads = model.backbone, model.heads
    if not isinstance(backbone, STPN) or not isinstance(heads, MotionNetHeads):
        raise TypeError(
            "the release's format holds an STPN backbone with MotionNetHeads, got "
            f"{type(backbone).__name__} and {type(heads).__name__}"
        )
    names: dict[str, str] = {}
    for j in range(len(backbone.stem)):
        names[f"backbone.stem.{j}.conv"] = f"stpn.conv_pre_{j + 1}"
        names[f"backbone.stem.{j}.bn"] = f"stpn.bn_pre_{j + 1}"
    levels = [(f"backbone.encoder.{i}", level) for i, level in enumerate(backbone.encoder)]
    levels += [(f"backbone.decoder.{i}", level) for i, level in enumerate(backbone.decoder)]
    for n, (path, level) in enumerate(levels, start=1):
        for j in range(len(level.convs)):
            names[f"{path}.convs.{j}.conv"] = f"stpn.conv{n}_{j + 1}"
            names[f"{path}.convs.{j}.bn"] = f"stpn.bn{n}_{j + 1}"
        if getattr(level, "temporal", None) is not None:
            names[f"{path}.temporal.conv"] = f"stpn.conv3d_{n}.conv3d"
            names[f"{path}.temporal.bn"] = f"stpn.conv3d_{n}.bn3d"
    for ours, theirs in _HEAD_NAMES.items():
        if getattr(heads, ours) is not None:
            names[f"heads.{ours}.hidden.conv"] = f"{theirs}.conv1"
            names[f"heads.{ours}.hidden.bn"] = f"{theirs}.bn1"
            names[f"heads.{ours}.out"] = f"{theirs}.conv2"
    return names


def official_key_map(model: MotionNet) -> dict[str, str]:
    """Map every key of ``model.state_dict()`` to its key in a release checkpoint
    (with the ``module.`` prefix)."""
    modules = official_module_names(model)
    key_map = {}
    for key in model.state_dict():
        path, leaf = key.rsplit(".", 1)
        if path not in modules:
            raise TypeError(f"{key!r} has no counterpart in the release's MotionNet")
        key_map[key] = f"{DATA_PARALLEL_PREFIX}{modules[path]}.{leaf}"
    return key_map


def save_official_checkpoint(model: MotionNet, path: str | Path, mgda: bool = False) -> None:
    """Write ``model``'s weights as the release does: ``{"model_state_dict": {"module.<name>":
    tensor}}``, or with ``mgda`` as its MGDA scripts do (``encoder_state_dict`` with the
    ``module.stpn.*`` keys, ``head_state_dict`` with the heads'); loadable by the authors' code
    and by ``load_official_checkpoint``."""
    key_map = official_key_map(model)
    state = OrderedDict(
        (key_map[key], value.detach().cpu().clone()) for key, value in model.state_dict().items()
    )
    if not mgda:
        torch.save({STATE_DICT_KEY: state}, Path(path))
        return
    encoder_prefix = DATA_PARALLEL_PREFIX + "stpn."
    encoder = OrderedDict((k, v) for k, v in state.items() if k.startswith(encoder_prefix))
    heads = OrderedDict((k, v) for k, v in state.items() if not k.startswith(encoder_prefix))
    torch.save(dict(zip(MGDA_KEYS, (encoder, heads), strict=True)), Path(path))


def load_official_checkpoint(path: str | Path) -> nn.Module:
    """Read a release checkpoint into our ``MotionNet``, returned in eval mode on the CPU.

    The input width and the head sizes follow the shapes stored in the file; everything else
    must match the release's network exactly. Raises ``FileNotFoundError`` for a missing file
    and ``OfficialCheckpointError`` for a file that cannot be read without unpickling arbitrary
    objects, a foreign checkpoint, or weights of another architecture (naming the missing and
    unexpected keys and the shapes that differ).
    """
    path = Path(path)
    state = _read_state_dict(path)
    model = build_official_architecture(**_sizes_from(state))
    key_map = official_key_map(model)
    own = model.state_dict()
    expected = {theirs: own[ours] for ours, theirs in key_map.items()}

    missing = [k for k in expected if k not in state and not k.endswith(tuple(_OPTIONAL_LEAVES))]
    unexpected = [k for k in state if k not in expected]
    shapes = [
        f"{k}: file {list(state[k].shape)}, expected {list(v.shape)}"
        for k, v in expected.items()
        if k in state and state[k].shape != v.shape
    ]
    if missing or unexpected or shapes:
        parts = [
            f"{len(items)} {what} ({_first_few(items)})"
            for what, items in (
                ("missing keys", missing),
                ("unexpected keys", unexpected),
                ("shapes differ", shapes),
            )
            if items
        ]
        raise OfficialCheckpointError(
            f"{path}: not a checkpoint of the release's MotionNet architecture: " + "; ".join(parts)
        )
    weights = {ours: state[theirs] for ours, theirs in key_map.items() if theirs in state}
    model.load_state_dict(weights, strict=False)
    return model.eval()


def _first_few(items: list[str]) -> str:
    return ", ".join(items[:_SHOW]) + (", ..." if len(items) > _SHOW else "")


def _read_state_dict(path: Path) -> dict[str, torch.Tensor]:
    """The ``model_state_dict`` of a checkpoint file (or the union of an MGDA file's encoder and
    head dicts), every key with the ``module.`` prefix (added where a file saved without
    ``DataParallel`` lacks it)."""
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint file not found: {path}")
    try:
        checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        # torch's own message advises weights_only=False; keep only the line saying what failed.
        after = str(err).partition("WeightsUnpickler error:")[2].strip()
        detail = after.splitlines()[0].split(". ")[0] if after else type(err).__name__
        raise OfficialCheckpointError(
            f"{path}: refused, torch.load(weights_only=True) cannot read it: it holds objects "
            f"other than tensors and plain containers, or is no torch checkpoint ({detail})"
        ) from err
    except (RuntimeError, EOFError, OSError) as err:
        raise OfficialCheckpointError(f"{path}: not a readable torch checkpoint: {err}") from err
    mgda = isinstance(checkpoint, dict) and all(k in checkpoint for k in MGDA_KEYS)
    if not isinstance(checkpoint, dict) or not (STATE_DICT_KEY in checkpoint or mgda):
        found = sorted(checkpoint)[:_SHOW] if isinstance(checkpoint, dict) else type(checkpoint)
        raise OfficialCheckpointError(
            f"{path}: foreign checkpoint, expected a dict with {STATE_DICT_KEY!r} (or, from the "
            f"MGDA scripts, {' and '.join(repr(k) for k in MGDA_KEYS)}), found {found}"
        )
    state: dict[str, torch.Tensor] = {}
    for part in MGDA_KEYS if STATE_DICT_KEY not in checkpoint else (STATE_DICT_KEY,):
        for key, value in _tensors(path, part, checkpoint[part]).items():
            if key in state:
                raise OfficialCheckpointError(
                    f"{path}: key {key!r} is in both {MGDA_KEYS[0]!r} and {MGDA_KEYS[1]!r}"
                )
            state[key] = value
    return state


def _tensors(path: Path, part: str, raw: object) -> dict[str, torch.Tensor]:
    """The ``part`` dict of a checkpoint, every key with the ``module.`` prefix."""
    if not isinstance(raw, dict):
        raise OfficialCheckpointError(
            f"{path}: foreign checkpoint, {part!r} is a {type(raw).__name__}, "
            "expected a dict of tensors"
        )
    state = {}
    for key, value in raw.items():
        if not isinstance(key, str) or not isinstance(value, torch.Tensor):
            raise OfficialCheckpointError(
                f"{path}: {part!r} entry {key!r} is a {type(value).__name__}, "
                "expected a tensor under a string key"
            )
        state[key if key.startswith(DATA_PARALLEL_PREFIX) else DATA_PARALLEL_PREFIX + key] = value
    return state


def _sizes_from(state: dict[str, torch.Tensor]) -> dict[str, int]:
    """Input width and head sizes read off the first and last convs (defaults where absent)."""
    sizes = {}
    probes = {
        "in_channels": ("stpn.conv_pre_1.weight", 1, 1),
        "num_classes": ("cell_classify.conv2.weight", 0, 1),
        "num_states": ("state_classify.conv2.weight", 0, 1),
        "future_steps": ("motion_pred.conv2.weight", 0, 2),
    }
    for name, (key, dim, per) in probes.items():
        weight = state.get(DATA_PARALLEL_PREFIX + key)
        if weight is not None and weight.dim() == 4 and weight.shape[dim] >= per:
            sizes[name] = weight.shape[dim] // per
    return sizes
