"""Structured configs: dataclass schemas of the data, grid, model, loss, optim and speed groups.

``validate_config(cfg)`` runs at the start of ``motionnet-train`` / ``motionnet-eval`` and checks
the composed config against these schemas before anything is built or written:

- an unknown key (one that neither the schema nor, for a ``_target_`` node, the target's
  constructor knows), a wrong type, an out-of-range value are refused with the key's full path
  and the expected value, as ``ConfigError("config data.num_frames=9: expected an int in 2..7")``;
- cross-field rules: the x/y crop is a whole number of voxels, the backbone's frames and height
  channels match the data, STPN needs H and W divisible by 16, ``metrics.border`` leaves cells
  to evaluate, and the grid's estimated memory need (``estimate_memory_bytes``) fits the
  machine's memory.

The schemas are dataclasses (the types and bounds of the fields code reads) without defaults:
those are written once, in the YAML under ``conf/`` (a key the YAML leaves out takes its
target's constructor default, which the cross-field rules read). A ``_target_`` node also
accepts every keyword its target takes, so a new constructor argument needs no schema edit.
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import os
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from motionnet_pl.errors import ConfigError, in_multirun


# ---------------------------------------------------------------------------------- schemas
# The schemas hold no defaults: the YAML under conf/ (or a target's constructor) is the one copy.
# A field is checked when the composed node has it. Metadata: ``ge`` / ``gt`` / ``le`` bounds,
# ``choices``, ``length`` for lists, ``increasing``.
def _f(**rules: Any) -> Any:
    return field(metadata=rules)


@dataclass
class GridSchema:
    """``data.grid``: crop (m, strict bounds) and voxel size (m)."""

    _target_: str
    x_range: list[float] = _f(length=2)
    y_range: list[float] = _f(length=2)
    z_range: list[float] = _f(length=2)
    voxel_size: list[float] = _f(length=3, gt=0)


@dataclass
class SyntheticSchema:
    """``data.synthetic``: keyword arguments of ``synth.generate_dataset``."""

    num_scenes: int = _f(ge=1)
    seed: int
    duration_s: float = _f(gt=0)
    workers: int = _f(ge=1)
    # Shares of the scenes in train, val and test (generate_dataset checks that they sum to 1).
    splits: list[float] | None = _f(length=3, ge=0)
    # synth.config.WorldConfig as a dict; its keys, categories and weights are checked there.
    world: dict[str, Any] | None


@dataclass
class DataSchema:
    """``data``: the DataModule (dataset root, cache, clip settings, loaders)."""

    _target_: str
    root: str | None
    cache_dir: str
    synthetic: SyntheticSchema | None
    grid: GridSchema
    num_frames: int = _f(ge=2, le=7)
    frame_spacing: int = _f(ge=1)
    future_steps: int = _f(ge=1)
    ego_compensation: bool
    workers: int = _f(ge=1)
    batch_size: int = _f(ge=1)
    eval_batch_size: int = _f(ge=1)
    num_workers: int = _f(ge=0)
    pin_memory: bool
    persistent_workers: bool
    pairs: bool
    split: str = _f(choices=("auto", "release", "devkit", "root"))
    train_clips: str = _f(choices=("all", "keyframes"))
    limit_clips: int | None = _f(ge=1)
    on_error: str = _f(choices=("skip", "raise"))
    on_bad_clip: str = _f(choices=("skip", "raise"))
    strict_categories: bool


@dataclass
class BackboneSchema:
    """``model.backbone``: any backbone; ``in_channels`` = Z cells, ``num_frames`` = T."""

    _target_: str
    in_channels: int = _f(ge=1)
    num_frames: int = _f(ge=2, le=7)


@dataclass
class HeadsSchema:
    """``model.heads``: the three heads on the backbone's feature map."""

    _target_: str
    in_channels: int = _f(ge=1)
    num_classes: int = _f(ge=2)
    num_states: int = _f(ge=2)
    future_steps: int = _f(ge=1)


@dataclass
class ModelSchema:
    """``model``: a network; MotionNet = backbone + heads."""

    _target_: str
    backbone: BackboneSchema | None
    heads: HeadsSchema | None


@dataclass
class LossTermSchema:
    """``loss.terms.<name>``: one term; ``weight`` multiplies it in the sum."""

    _target_: str
    weight: float = _f(ge=0)
    class_weights: list[float] | None = _f(length=5, ge=0)
    state_weights: list[float] | None = _f(length=2, ge=0)


@dataclass
class LossSchema:
    """``loss``: the terms, name -> term (null drops a term)."""

    terms: dict[str, LossTermSchema | None]


@dataclass
class OptimizerSchema:
    """``optim.optimizer``: a ``torch.optim`` partial."""

    _target_: str
    _partial_: bool
    lr: float = _f(gt=0)
    weight_decay: float = _f(ge=0)


@dataclass
class SchedulerSchema:
    """``optim.scheduler``: an LR scheduler partial (epochs)."""

    _target_: str
    _partial_: bool
    milestones: list[int] = _f(ge=1, increasing=True)
    gamma: float = _f(gt=0, le=1)
    timing: str = _f(choices=("lightning", "release"))


@dataclass
class OptimSchema:
    """``optim``: optimizer and LR schedule."""

    optimizer: OptimizerSchema
    scheduler: SchedulerSchema | None
    mgda: dict[str, Any] | None


@dataclass
class InferenceSchema:
    """``speed.inference``: ``compile_for_inference`` arguments used by the test loop."""

    precision: str = _f(choices=("auto", "fp32", "bf16", "int8"))
    backend: str | None
    channels_last: bool
    fold_bn: bool
    compile: bool
    frame_by_frame: bool
    calibration_clips: int | None = _f(ge=1)  # int8: train clips the scales are observed on
    int8_backend: str = _f(choices=("openvino", "pt2e"))


# Lightning's ``Trainer(precision=...)`` values (lightning.fabric.connector._PRECISION_INPUT).
PRECISIONS = (
    "64-true", "32-true", "16-mixed", "bf16-mixed", "16-true", "bf16-true",
    "transformer-engine", "transformer-engine-float16", "64", "32", "16", "bf16", 64, 32, 16,
)  # fmt: skip


@dataclass
class SpeedSchema:
    """``speed``: the numeric precision (``trainer.precision`` reads it) and the training and
    evaluation speed switches of ``MotionNetModule``."""

    precision: Any = _f(choices=("auto", *PRECISIONS))  # auto: training.precision module
    channels_last: bool
    compile: bool | dict[str, Any]
    fused_optimizer: bool
    keep_freed_memory: bool
    inference: InferenceSchema | None


# Which weights the test after training uses: the last epoch's (the release) or the best on val.
TEST_CHECKPOINTS = ("last", "best")

GROUP_SCHEMAS: dict[str, type] = {
    "data": DataSchema,
    "model": ModelSchema,
    "loss": LossSchema,
    "optim": OptimSchema,
    "speed": SpeedSchema,
}


# ------------------------------------------------------------------------------- checking
def _describe(tp: Any) -> str:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        return " or ".join(_describe(a) for a in args)
    if origin is list:
        return f"a list of {_describe(args[0])}" if args else "a list"
    if origin is dict:
        return "a mapping"
    if dataclasses.is_dataclass(tp):
        return "a mapping"
    return {type(None): "null"}.get(tp, getattr(tp, "__name__", str(tp)))


def _fmt(value: Any) -> str:
    return repr(value) if isinstance(value, str) else str(value).replace(" ", "")


def _fail(path: str, value: Any, expected: str) -> None:
    raise ConfigError(f"config {path}={_fmt(value)}: expected {expected}")


def _target_signature(target: Any) -> inspect.Signature | None:
    """The signature of a ``_target_``; None when it cannot be located or read."""
    from hydra._internal.utils import _locate

    try:
        return inspect.signature(_locate(str(target)))
    except Exception:  # noqa: BLE001 - instantiate reports an unknown target with its own message
        return None


def _target_params(target: Any) -> set[str] | None:
    """Keyword names a ``_target_`` takes; None when it takes ``**kwargs`` or cannot be read."""
    sig = _target_signature(target)
    if sig is None:
        return None
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in sig.parameters.values()):
        return None
    return {n for n, p in sig.parameters.items() if p.kind is not inspect.Parameter.VAR_POSITIONAL}


def _with_target_defaults(node: Mapping[str, Any]) -> dict[str, Any]:
    """``node`` over the keyword defaults of its ``_target_``'s constructor: the values the
    built object will have where the config leaves a key out."""
    sig = _target_signature(node["_target_"]) if "_target_" in node else None
    params = sig.parameters.values() if sig is not None else ()
    defaults = {p.name: p.default for p in params if p.default is not inspect.Parameter.empty}
    return {**defaults, **node}


def _check_bounds(path: str, value: Any, meta: Mapping[str, Any]) -> None:
    items = value if isinstance(value, list) else [value]
    nums = [v for v in items if isinstance(v, int | float) and not isinstance(v, bool)]
    if "ge" in meta and "le" in meta and any(not meta["ge"] <= v <= meta["le"] for v in nums):
        _fail(path, value, f"a value in {meta['ge']}..{meta['le']}")
    for key, ok, word in (
        ("ge", lambda v, b: v >= b, ">="),
        ("gt", lambda v, b: v > b, ">"),
        ("le", lambda v, b: v <= b, "<="),
    ):
        if key in meta and any(not ok(v, meta[key]) for v in nums):
            what = "values" if isinstance(value, list) else "a value"
            _fail(path, value, f"{what} {word} {meta[key]}")
    if any(isinstance(v, float) and not math.isfinite(v) for v in nums):
        _fail(path, value, "finite numbers")
    if "choices" in meta and value not in meta["choices"]:
        _fail(path, value, f"one of {', '.join(map(str, meta['choices']))}")
    if "length" in meta and isinstance(value, list) and len(value) != meta["length"]:
        _fail(path, value, f"a list of {meta['length']} values")
    if (
        meta.get("increasing")
        and isinstance(value, list)
        and any(b <= a for a, b in zip(value, value[1:], strict=False))
    ):
        _fail(path, value, "strictly increasing values")


def _check_value(path: str, value: Any, tp: Any, meta: Mapping[str, Any]) -> None:
    """Check ``value`` (plain Python, resolved) against the annotation ``tp``."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        if value is None and type(None) in args:
            return
        inner = [a for a in args if a is not type(None)]
        if len(inner) == 1:
            _check_value(path, value, inner[0], meta)
            return
        for option in inner:
            try:
                _check_value(path, value, option, meta)
                return
            except ConfigError:
                continue
        _fail(path, value, _describe(tp))
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, Mapping):
            _fail(path, value, f"a mapping of {tp.__name__} fields")
        _check_node(path, value, tp)
        return
    if origin is dict:
        if not isinstance(value, Mapping):
            _fail(path, value, "a mapping")
        for key, item in value.items():
            _check_value(f"{path}.{key}", item, args[1], {})
        return
    if origin is list:
        if not isinstance(value, list | tuple):
            _fail(path, value, _describe(tp))
        for i, item in enumerate(value):
            _check_value(f"{path}[{i}]", item, args[0], {})
        _check_bounds(path, list(value), meta)
        return
    ok = {
        bool: isinstance(value, bool),
        int: isinstance(value, int) and not isinstance(value, bool),
        float: isinstance(value, int | float) and not isinstance(value, bool),
        str: isinstance(value, str),
    }.get(tp, True)
    if not ok:
        _fail(path, value, f"{_describe(tp)}, got {type(value).__name__}")
    _check_bounds(path, value, meta)


def _check_node(path: str, node: Mapping[str, Any], schema: type) -> None:
    hints = typing.get_type_hints(schema)
    fields = {f.name: f for f in dataclasses.fields(schema)}
    allowed = set(fields)
    if "_target_" in node:
        params = _target_params(node["_target_"])
        if params is None:
            allowed = None  # the target takes **kwargs: any key may be its argument
        else:
            allowed = {"_target_", "_partial_", "_recursive_", "_convert_", "_args_"} | params
            allowed |= {n for n in fields if n in node and n in params}
    for key in node:
        if allowed is not None and key not in allowed:
            known = sorted(k for k in allowed if not k.startswith("_")) + ["_target_"]
            raise ConfigError(
                f"config {path}.{key}: unknown key; expected one of {', '.join(known)}"
            )
    for name, f in fields.items():
        if name in node:
            _check_value(f"{path}.{name}", node[name], hints[name], f.metadata)


# Bytes per BEV cell per clip that a training step holds at least (``estimate_memory_bytes``).
_INPUT_BYTES = 4  # float32 occupancy, per height cell and frame
_TARGET_BYTES_PER_STEP = 9  # disp float32 x 2 + valid bool, per future step
_TARGET_BYTES = 37  # cat float32 x 5, non_empty bool, instance and state int64
# Full-resolution features kept for the backward pass (float32 values per cell): per frame,
# two 32-channel convs, each with its BatchNorm output; once, the last decoder level (64-channel
# concatenation, two 32-channel convs with BN) and the three heads (32-channel conv + BN,
# then 5 + 2 + 40 outputs). Coarser levels and the optimizer's state come on top.
_FEATURES_PER_FRAME = 2 * 2 * 32
_FEATURES_ONCE = 64 + 2 * 2 * 32 + 3 * 2 * 32 + 5 + 2 + 40


def estimate_memory_bytes(cells: int, height: int, frames: int, future_steps: int, clips: int):
    """Lower bound of the memory (bytes) one training batch needs on a BEV grid of ``cells``
    (H x W) cells and ``height`` (Z) height cells: the dense input ``[clips, T, Z, H, W]``, the
    dense targets and the network's full-resolution features, per clip of the batch.

    Per cell and clip: ``4 T Z + 9 F + 37 + 4 (128 T + 431)`` bytes, e.g. 4,761 for
    T = 5, Z = 13, F = 20.
    """
    per_cell = (
        _INPUT_BYTES * frames * height
        + _TARGET_BYTES_PER_STEP * future_steps
        + _TARGET_BYTES
        + 4 * (_FEATURES_PER_FRAME * frames + _FEATURES_ONCE)
    )
    return int(cells) * int(clips) * per_cell


def machine_memory_bytes() -> int | None:
    """Physical memory of this machine (bytes), or the cgroup's limit when lower; None when
    neither can be read."""
    limits = []
    try:
        limits.append(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        pass
    try:
        text = Path("/sys/fs/cgroup/memory.max").read_text().strip()
        if text.isdigit():
            limits.append(int(text))
    except OSError:
        pass
    return min(limits) if limits else None


def _bytes(n: float) -> str:
    for unit in ("B", "KB", "MB", "GB"):
        if n < 1000:
            return f"{n:.1f} {unit}"
        n /= 1000
    return f"{n:.1f} TB"


def memory_refusal(need: int, what: str, advice: str) -> str | None:
    """``<what>: about <need> of memory, more than this machine's <memory>; <advice>`` when
    ``need`` (bytes) exceeds ``machine_memory_bytes()``, else None."""
    have = machine_memory_bytes()
    if have is None or need <= have:
        return None
    return (
        f"{what}: about {_bytes(need)} of memory, more than this machine's {_bytes(have)}; {advice}"
    )


def _check_memory(data: Mapping[str, Any], cells: dict[str, int]) -> None:
    """Refuse a grid whose estimated need (``estimate_memory_bytes``) exceeds the machine's."""
    if not all(k in cells for k in ("x_range", "y_range", "z_range")):
        return
    h, w, z = cells["x_range"], cells["y_range"], cells["z_range"]
    keys = ("num_frames", "future_steps", "batch_size", "eval_batch_size")
    if not all(isinstance(data.get(k), int) for k in keys):
        return
    frames, steps = data["num_frames"], data["future_steps"]
    batch = data["batch_size"] * (2 if data.get("pairs") else 1)
    clips = max(batch, data["eval_batch_size"])
    refusal = memory_refusal(
        estimate_memory_bytes(h * w, z, frames, steps, clips),
        f"{h} x {w} x {z} cells, {frames} frames and {clips} clips per batch (estimate: input, "
        "targets and the network's full-resolution features)",
        "use a coarser data.grid.voxel_size, a smaller crop or a smaller data.batch_size",
    )
    if refusal:
        voxel = data.get("grid", {}).get("voxel_size")
        _fail("data.grid.voxel_size", voxel, f"a grid that fits in memory: {refusal}")


def _check_border(metrics: Mapping[str, Any], cells: dict[str, int]) -> None:
    """``metrics.border`` cells dropped on each side must leave at least one cell."""
    border = metrics.get("border") if isinstance(metrics, Mapping) else None
    if not isinstance(border, int) or isinstance(border, bool) or "x_range" not in cells:
        return
    h, w = cells["x_range"], cells.get("y_range", cells["x_range"])
    if border < 0 or 2 * border >= min(h, w):
        _fail(
            "metrics.border",
            border,
            f"a value in 0..{(min(h, w) - 1) // 2}: {border} cells dropped on each side of the "
            f"{h} x {w} cells of data.grid leave none to evaluate",
        )


def _cross_checks(groups: dict[str, Any]) -> None:
    # Keys a config leaves out take their constructor's defaults (the data module's, the grid's).
    data = _with_target_defaults(groups.get("data") or {})
    model = groups.get("model") or {}
    grid = data.get("grid") or {}
    grid = _with_target_defaults(grid) if isinstance(grid, Mapping) else {}
    voxel = grid.get("voxel_size")
    cells: dict[str, int] = {}
    if voxel and len(voxel) == 3:
        for axis, name in ((0, "x_range"), (1, "y_range"), (2, "z_range")):
            if name not in grid:
                continue
            lo, hi = grid[name]
            if not hi > lo:
                _fail(f"data.grid.{name}", [lo, hi], "[min, max] with max > min")
            n = (hi - lo) / voxel[axis]
            cells[name] = math.ceil(round(n, 6))
            # Z is ceil(5 / 0.4) = 13 by the SPEC; x and y must tile exactly.
            if axis < 2 and abs(n - round(n)) > 1e-6:
                _fail(
                    f"data.grid.{name}",
                    [lo, hi],
                    f"a crop whose extent {hi - lo:g} m is a multiple of "
                    f"data.grid.voxel_size[{axis}]={voxel[axis]:g} m ({n:.4g} cells)",
                )
    backbone = model.get("backbone") or {}
    if "num_frames" in backbone and "num_frames" in data:
        if backbone["num_frames"] != data["num_frames"]:
            _fail(
                "model.backbone.num_frames",
                backbone["num_frames"],
                f"data.num_frames={data['num_frames']}",
            )
    if "in_channels" in backbone and "z_range" in cells:
        if backbone["in_channels"] != cells["z_range"]:
            _fail(
                "model.backbone.in_channels",
                backbone["in_channels"],
                f"the {cells['z_range']} height cells of data.grid",
            )
    if str(backbone.get("_target_", "")).endswith("stpn.STPN"):
        for name in ("x_range", "y_range"):
            if name in cells and cells[name] % 16:
                _fail(
                    f"data.grid.{name}",
                    grid[name],
                    f"a multiple of 16 cells for the STPN's 4 down-samplings, "
                    f"got {cells[name]} cells",
                )
    heads = model.get("heads") or {}
    steps = data.get("future_steps")
    if "future_steps" in heads and steps is not None and heads["future_steps"] != steps:
        _fail("model.heads.future_steps", heads["future_steps"], f"data.future_steps={steps}")
    _check_border(groups.get("metrics") or {}, cells)
    if groups.get("data"):
        _check_memory(data, cells)


def validate_config(cfg: DictConfig) -> None:
    """Check the data, model, loss, optim and speed groups of a composed config (see module doc).

    Raises ``ConfigError`` naming the first bad key path and what was expected.
    """
    groups: dict[str, Any] = {}
    for name, schema in GROUP_SCHEMAS.items():
        if name not in cfg or cfg[name] is None:
            continue
        try:
            node = OmegaConf.to_container(cfg[name], resolve=True)
        except Exception as err:  # noqa: BLE001 - a broken interpolation: name the group
            raise ConfigError(f"config {name}: cannot resolve ({err})") from None
        groups[name] = node
        if not isinstance(node, Mapping):
            _fail(name, node, "a mapping")
        # The static model and other networks without backbone/heads skip those schemas.
        _check_node(name, node, schema)
    metrics = cfg.get("metrics")
    if metrics is not None:
        try:
            groups["metrics"] = OmegaConf.to_container(metrics, resolve=True)
        except Exception as err:  # noqa: BLE001 - a broken interpolation: name the group
            raise ConfigError(f"config metrics: cannot resolve ({err})") from None
    _cross_checks(groups)
    if "test_checkpoint" in cfg and cfg.test_checkpoint not in TEST_CHECKPOINTS:
        _fail("test_checkpoint", cfg.test_checkpoint, f"one of {', '.join(TEST_CHECKPOINTS)}")
    _check_model_sources(cfg)


def _check_model_sources(cfg: DictConfig) -> None:
    """``registered_model_name`` (a registry name, with the model logged) and, in
    ``motionnet-eval`` (which has ``run_id``), ``check_eval_source``."""
    name = cfg.get("registered_model_name")
    if name is not None:
        if not isinstance(name, str) or not name.strip() or any(c in name for c in "/:"):
            _fail("registered_model_name", name, "a model registry name (no '/' or ':') or null")
        if not cfg.get("log_mlflow_model", True):
            _fail("registered_model_name", name, "log_mlflow_model=true (the model it registers)")
    if "run_id" in cfg:
        check_eval_source(cfg, sweep=in_multirun())


def check_eval_source(cfg: DictConfig, sweep: bool = False) -> None:
    """``motionnet-eval`` takes exactly one of ``ckpt_path`` and ``run_id`` (a sweep's own
    config may leave both to its jobs: ``sweep``)."""
    ckpt, run = (cfg.get(k) not in (None, "") for k in ("ckpt_path", "run_id"))
    if ckpt and run:
        raise ConfigError(
            f"config ckpt_path={cfg.ckpt_path} and run_id={cfg.run_id}: give one of them "
            "(a checkpoint file, or an MLflow run of the tracking store)"
        )
    if not (ckpt or run or sweep):
        raise ConfigError(
            "config ckpt_path: a value is required (give ckpt_path=..., or run_id=... for an "
            "MLflow run)"
        )
