"""What a checkpoint may start: a resume continues the run it belongs to with the config that
run had (``check_resume_config``); ``init_from`` starts a new run from its weights
(``resolve_init``). Both are decided from the file alone, before any MLflow run is opened."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from omegaconf import OmegaConf

from motionnet_pl.checkpoints.loader import CONFIG_KEY, CheckpointError, read_checkpoint
from motionnet_pl.errors import ConfigError

log = logging.getLogger(__name__)

TRAINING_KEY = "training"  # in the config a checkpoint carries: how its run trains
# The data and trainer settings that change what a run learns (the rest says where data lives
# or how long and how fast to train: a resume may change those).
TRAIN_DATA_KEYS = ("batch_size", "pairs", "train_clips", "limit_clips")
TRAINER_KEYS = ("accumulate_grad_batches", "gradient_clip_val", "gradient_clip_algorithm")
# The groups of the carried config a resume must match (postprocess and metrics only change
# how the run is evaluated).
COMPARED = ("model", "data", TRAINING_KEY)


def _plain(node: Any) -> Any:
    return OmegaConf.to_container(node, resolve=True) if OmegaConf.is_config(node) else node


def training_config(cfg: Any) -> dict[str, Any]:
    """How a run trains, as plain data keyed by config path: the ``optim`` and ``loss`` groups,
    ``seed``, the data settings of ``TRAIN_DATA_KEYS`` and the trainer's of ``TRAINER_KEYS``."""
    data = cfg.get("data") or {}
    trainer = cfg.get("trainer") or {}
    return {
        "optim": _plain(cfg.get("optim")),
        "loss": _plain(cfg.get("loss")),
        "seed": cfg.get("seed"),
        "data": {k: _plain(data[k]) for k in TRAIN_DATA_KEYS if k in data},
        "trainer": {k: _plain(trainer[k]) for k in TRAINER_KEYS if k in trainer},
    }


def run_config(cfg: Any) -> dict[str, Any]:
    """The config written into every checkpoint of a run: ``loader.checkpoint_config`` (model,
    data settings, postprocess, metrics, code version) and ``training_config``."""
    from motionnet_pl.checkpoints.loader import checkpoint_config

    return {**checkpoint_config(cfg), TRAINING_KEY: training_config(cfg)}


def _flat(group: str, node: Any) -> dict[str, Any]:
    from motionnet_pl.config.tree import flatten

    if group == TRAINING_KEY:  # its keys are config paths already
        return flatten(node or {})
    return flatten(node, prefix=f"{group}.") if isinstance(node, dict) else {group: node}


_UNSET = "<unset>"


def config_differences(carried: dict[str, Any], asked: dict[str, Any]) -> list[str]:
    """``key=carried (asked: key=asked)`` for each config path of ``COMPARED`` whose value
    differs between a checkpoint's config and the asked one (groups the checkpoint does not
    carry are not compared)."""
    out = []
    for group in COMPARED:
        if group not in carried:
            continue
        have, want = _flat(group, carried[group]), _flat(group, asked.get(group))
        for key in list(dict.fromkeys([*have, *want])):
            a, b = have.get(key, _UNSET), want.get(key, _UNSET)
            if a != b:
                out.append(f"{key}={a} (asked: {key}={b})")
    return out


def check_resume_config(cfg: Any, path: Path, ckpt: Any) -> None:
    """Refuse to resume ``path`` (its contents ``ckpt``) with another architecture, data
    settings or training settings than its run had: ``CheckpointError`` naming the first
    difference, checkpoint value against asked value. A file carrying no config (an older
    checkpoint, the authors' files) cannot be checked and is refused too."""
    carried = ckpt.get(CONFIG_KEY) if isinstance(ckpt, dict) else None
    if not isinstance(carried, dict) or not carried.get("model"):
        raise CheckpointError(
            f"ckpt_path={cfg.get('ckpt_path')}: {path} carries no run config (an older or a "
            "foreign checkpoint), so a resume cannot be checked against it; start a new run "
            f"from its weights with init_from={path}"
        )
    if TRAINING_KEY not in carried:
        log.warning(
            "%s carries no training settings (written before they were kept): optimizer, "
            "loss and seed of the resumed run are not checked",
            path,
        )
    diffs = config_differences(carried, run_config(cfg))
    if diffs:
        more = f" (+{len(diffs) - 1} more)" if len(diffs) > 1 else ""
        raise CheckpointError(
            f"ckpt_path={cfg.get('ckpt_path')}: {path} is of a run with {diffs[0]}{more}; a "
            "resume continues its run with that run's config: drop the changed overrides, or "
            f"start a new run from these weights with init_from={path}"
        )


def _targets(node: Any, prefix: str = "model") -> dict[str, str]:
    """``{path._target_: class}`` of every ``_target_`` in a model config."""
    out: dict[str, str] = {}
    if isinstance(node, dict):
        for k, v in node.items():
            if k == "_target_":
                out[f"{prefix}._target_"] = str(v)
            else:
                out.update(_targets(v, f"{prefix}.{k}"))
    return out


def check_architecture(cfg: Any, path: Path, ckpt: Any, what: str) -> None:
    """The network ``cfg.model`` builds must be the one whose weights ``ckpt`` holds: the same
    classes (``_target_`` paths, where the checkpoint carries its config) and parameter
    names and shapes. ``CheckpointError`` naming the first difference otherwise. The
    authors' files are left to ``load_weights``."""
    from hydra.utils import instantiate

    from motionnet_pl.checkpoints.loader import describe_mismatch

    if not isinstance(ckpt, dict) or "state_dict" not in ckpt:
        return
    carried = (ckpt.get(CONFIG_KEY) or {}).get("model")
    asked = _plain(cfg.model)
    if isinstance(carried, dict):
        have, want = _targets(carried), _targets(asked)
        for key in dict.fromkeys([*have, *want]):
            if have.get(key) != want.get(key):
                raise CheckpointError(
                    f"{what}: {path} holds another architecture: {key}={have.get(key, _UNSET)} "
                    f"(asked: {key}={want.get(key, _UNSET)})"
                )
    net = instantiate(cfg.model)
    state = {k[4:]: v for k, v in ckpt["state_dict"].items() if k.startswith("net.")}
    problems = describe_mismatch(net.state_dict(), state)
    if problems:
        raise CheckpointError(
            f"{what}: the weights in {path} do not fit the asked model: {problems}"
        )


def resolve_init(cfg: Any) -> tuple[str, str | None] | None:
    """``(checkpoint path, its run id or None)`` of ``cfg.init_from`` (a file, or a folder:
    its newest ``last.ckpt``), checked to fit the asked model; None without ``init_from``.

    The job then starts a new MLflow run (fresh optimizer, scheduler and epoch) from those
    weights, tagged ``source_run_id``. With ``ckpt_path=last`` (a job script relaunched as it
    is) a job that has a checkpoint of its own resumes it instead (``train.py``)."""
    from motionnet_pl.training.checkpointing import RUN_ID_FILE, find_last_checkpoint

    value = cfg.get("init_from")
    if value in (None, ""):
        return None
    if cfg.get("ckpt_path") not in (None, "", "last"):
        raise ConfigError(
            f"config init_from={value} and ckpt_path={cfg.ckpt_path}: give one: ckpt_path "
            "continues a checkpoint's run, init_from starts a new run from its weights (with "
            "ckpt_path=last: the job's own checkpoint when it has one, else init_from)"
        )
    if not cfg.get("train", True):
        raise ConfigError(
            f"config init_from={value} with train=false: nothing to train; test a "
            f"checkpoint's weights with train=false ckpt_path={value}"
        )
    path = find_last_checkpoint(value)
    if path is None:
        raise FileNotFoundError(f"init_from={value}: no such checkpoint file or folder")
    ckpt = read_checkpoint(path)
    check_architecture(cfg, path, ckpt, f"init_from={value}")
    id_file = path.parent / RUN_ID_FILE
    source = id_file.read_text().strip() if id_file.is_file() else None
    log.info("a new run from the weights of %s (MLflow run %s)", path, source or "unknown")
    return str(path), source or None
