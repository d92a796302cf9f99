"""Checkpoints written atomically and found again: one job's own ``last.ckpt`` and MLflow run
(the job key: task plus identity overrides), for ``ckpt_path=last``."""

from __future__ import annotations

import contextlib
import errno
import logging
import os
import shutil
import socket
from pathlib import Path
from typing import Any

from lightning.pytorch.callbacks import ModelCheckpoint

from motionnet_pl.checkpoints.loader import read_checkpoint
from motionnet_pl.errors import UserError

log = logging.getLogger(__name__)


RUN_ID_FILE = "mlflow_run_id.txt"


JOB_KEY_FILE = "job_key.txt"  # beside the checkpoints: which job (task + overrides) wrote them


# Overrides that say how to start a job, not which job it is.
_NOT_IDENTITY = ("ckpt_path=", "train=", "test=", "hydra.", "hydra/")


LAST_NAME = "last.ckpt"


# ------------------------------------------------------------------------ atomic checkpoints
def _fsync_dir(directory: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


class CheckpointSpaceError(UserError, OSError):
    """No space left (or over quota) while writing a checkpoint; the temp file is gone and the
    previous checkpoint is kept."""


TMP_PREFIX = ".tmp-"


def temp_name(target: Path) -> Path:
    """The temp file a writer uses for ``target``: ``.tmp-<name>.<host>.<pid>`` beside it (the
    host and process name its owner, for ``remove_stale_temps``)."""
    return target.with_name(f"{TMP_PREFIX}{target.name}.{socket.gethostname()}.{os.getpid()}")


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # alive, another user's
    return True


def remove_stale_temps(folder: str | Path) -> list[Path]:
    """Remove the temp checkpoint files in ``folder`` whose writer (a process of this host) is
    dead; files of live writers and of other hosts are left. Returns the paths removed."""
    folder, host, removed = Path(folder), socket.gethostname(), []
    if not folder.is_dir():
        return removed
    for p in folder.glob(f"{TMP_PREFIX}*"):
        rest, _, pid = p.name.rpartition(".")
        if not pid.isdigit() or not rest.endswith(f".{host}"):
            continue  # another host's writer (or not a temp file of ours): left alone
        if int(pid) == os.getpid() or _pid_alive(int(pid)):
            continue
        with contextlib.suppress(OSError):
            size = p.stat().st_size
            p.unlink()
            removed.append(p)
            log.warning("removed %s (%.1f MB), left by a writer that died", p, size / 1e6)
    return removed


def _state_bytes(trainer: Any) -> int:
    """Bytes of the tensors a checkpoint of ``trainer`` holds (weights, optimizer state)."""
    import torch

    def size(obj: Any) -> int:
        if isinstance(obj, torch.Tensor):
            return obj.numel() * obj.element_size()
        if isinstance(obj, dict):
            return sum(size(v) for v in obj.values())
        if isinstance(obj, list | tuple):
            return sum(size(v) for v in obj)
        return 0

    total = size(trainer.lightning_module.state_dict()) if trainer.lightning_module else 0
    return total + sum(size(o.state_dict().get("state", {})) for o in trainer.optimizers)


def _space_error(trainer: Any, target: Path, err: OSError) -> CheckpointSpaceError:
    need = max(_state_bytes(trainer), target.stat().st_size if target.is_file() else 0)
    try:
        free = f"{shutil.disk_usage(target.parent).free / 1e6:.1f} MB free"
    except OSError:
        free = "free space unknown"
    return CheckpointSpaceError(
        f"{target}: cannot write the checkpoint ({err.strerror or err}): one needs about "
        f"{need / 1e6:.1f} MB, {free} in {target.parent}; the temp file is removed and the "
        "previous checkpoint kept: free space, then resume with ckpt_path=last"
    )


def atomic_save(trainer: Any, target: Path, weights_only: bool = False) -> None:
    """``trainer.save_checkpoint`` to a temp file beside ``target``, fsync, ``os.replace``.

    On a failed write the temp file is removed; no space left or a quota is a
    ``CheckpointSpaceError`` saying how much space a checkpoint needs and what is free."""
    tmp = temp_name(target)
    try:
        trainer.save_checkpoint(str(tmp), weights_only)
        if trainer.is_global_zero:
            with open(tmp, "rb+") as f:
                os.fsync(f.fileno())
            os.replace(tmp, target)
            _fsync_dir(target.parent)
    except OSError as err:
        with contextlib.suppress(OSError):
            tmp.unlink()
        if err.errno in (errno.ENOSPC, errno.EDQUOT):
            raise _space_error(trainer, target, err) from None
        raise
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def repair_epoch_progress(trainer: Any) -> None:
    """Count the running epoch as started, as an uninterrupted run does.

    Lightning (2.6) resumed from a checkpoint written at the last batch of an epoch goes on
    into the next epoch without counting it as ready and started; a checkpoint written in that
    epoch then resumes as if the epoch had not begun, one or more steps off an uninterrupted
    run (found by the kill-at-random-steps soak). In a batch of epoch ``E`` (0-based) an
    uninterrupted run has ``E + 1`` epochs ready and started; this sets that where it is less
    (a no-op otherwise)."""
    progress = trainer.fit_loop.epoch_progress
    want = trainer.current_epoch + 1
    for counts in (progress.total, progress.current):
        counts.ready = max(counts.ready, want)
        counts.started = max(counts.started, want)


class AtomicModelCheckpoint(ModelCheckpoint):
    """``ModelCheckpoint`` writing each file atomically (``atomic_save``: temp file in the same
    folder, fsync, ``os.replace``; disk full is one line and no temp file left). Same
    arguments; ``every_n_train_steps=N`` gives step checkpoints. At setup, temp files of dead
    writers in its folder are removed; each training batch repairs Lightning's epoch count
    after a resume (``repair_epoch_progress``)."""

    def setup(self, trainer: Any, pl_module: Any, stage: str) -> None:
        super().setup(trainer, pl_module, stage)
        if self.dirpath and trainer.is_global_zero:
            remove_stale_temps(self.dirpath)

    def on_train_batch_start(self, trainer: Any, pl_module: Any, batch: Any, batch_idx: int):
        super().on_train_batch_start(trainer, pl_module, batch, batch_idx)
        repair_epoch_progress(trainer)

    def _save_checkpoint(self, trainer: Any, filepath: str) -> None:
        if type(self._fs).__name__ != "LocalFileSystem":
            super()._save_checkpoint(trainer, filepath)  # remote stores: their own semantics
            return
        atomic_save(trainer, Path(filepath), self.save_weights_only)
        self._last_global_step_saved = trainer.global_step
        self._last_checkpoint_saved = filepath
        if trainer.is_global_zero:
            for logger in trainer.loggers:
                logger.after_save_checkpoint(self)


# ------------------------------------------------------------------------------ resuming
def job_key(task_name: str, overrides: list[str]) -> str:
    """The identity of a job: its task and its command-line overrides (sorted, without
    ``ckpt_path``, ``train``, ``test`` and ``hydra.*``), as a short hash. A multirun's jobs
    differ in their sweep overrides, so each has its own key; a relaunch with
    ``ckpt_path=last`` keeps it."""
    import hashlib

    kept = sorted(o for o in overrides if not o.lstrip("+~").startswith(_NOT_IDENTITY))
    text = "\n".join([str(task_name), *kept])
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def find_last_checkpoint(
    search: str | Path, exclude: str | Path | None = None, key: str | None = None
) -> Path | None:
    """The newest ``last.ckpt`` below ``search`` (a folder of runs; ``exclude``: this run's own
    output folder) whose folder's ``job_key.txt`` is ``key`` (any, when ``key`` is None);
    ``search`` may also be a checkpoint file itself."""
    search = Path(search)
    if search.is_file():
        return search
    if not search.is_dir():
        return None
    skip = Path(exclude).resolve() if exclude else None

    def same_job(p: Path) -> bool:
        if key is None:
            return True
        f = p.parent / JOB_KEY_FILE
        return f.is_file() and f.read_text().strip() == key

    found = [
        p
        for p in search.rglob(LAST_NAME)
        if p.is_file() and (skip is None or skip not in p.resolve().parents) and same_job(p)
    ]
    return max(found, key=lambda p: p.stat().st_mtime_ns) if found else None


def current_job_key(cfg: Any) -> str:
    """``job_key`` of the running Hydra job (its overrides; none outside Hydra)."""
    from motionnet_pl.tracking.runs import job_overrides

    return job_key(str(cfg.get("task_name")), job_overrides())


def resolve_resume(cfg: Any) -> tuple[str | None, str | None]:
    """``(checkpoint path, MLflow run id)`` for ``cfg.ckpt_path``.

    ``last``: the newest ``last.ckpt`` under ``paths.run_dir/<task_name>/`` (or its multirun
    folder ``<task_name>_multirun/``) written by this
    same job (``job_key``: the same task and overrides; in a multirun the same job, not the
    newest file of the sweep); None, with a warning, when there is none (a first start). A
    folder: the newest ``last.ckpt`` below it; a file: that file. The run id is read from
    ``mlflow_run_id.txt`` beside the checkpoint, when present. To train (``train=true``), the
    checkpoint must carry the config asked now (``resume.check_resume_config``).
    """
    value = cfg.get("ckpt_path")
    if value in (None, ""):
        return None, None
    out_dir = cfg.paths.get("output_dir")
    if str(value) == "last":
        # A run's folders and a multirun's (hydra.sweep.dir: <task>_multirun).
        roots = [Path(cfg.paths.run_dir) / f"{cfg.task_name}{s}" for s in ("", "_multirun")]
        key = current_job_key(cfg)
        found = [find_last_checkpoint(r, exclude=out_dir, key=key) for r in roots]
        found = [p for p in found if p is not None]
        if not found:
            log.warning(
                "ckpt_path=last: no last.ckpt of this job (task and overrides) under %s yet; "
                "starting from scratch",
                " or ".join(map(str, roots)),
            )
            return None, None
        path = max(found, key=lambda p: p.stat().st_mtime_ns)
    else:
        path = find_last_checkpoint(value)
        if path is None:
            raise FileNotFoundError(f"ckpt_path={value}: no such checkpoint file or folder")
    remove_stale_temps(path.parent)  # a killed writer's temp file (a disk full, say)
    ckpt = read_checkpoint(path)  # empty, damaged or not weights-only: one line before any run
    if cfg.get("train", True):
        from motionnet_pl.training.resume import check_resume_config

        check_resume_config(cfg, path, ckpt)  # another model, data or training config: refused
    id_file = path.parent / RUN_ID_FILE
    run_id = id_file.read_text().strip() if id_file.is_file() else None
    log.info("resuming from %s (MLflow run %s)", path, run_id or "new")
    return str(path), run_id or None


def write_run_id(
    checkpoint_dirs: list[str | Path], run_id: str | None, key: str | None = None
) -> None:
    """Store the MLflow run id and the job key beside the checkpoints (atomically), for
    ``resolve_resume``."""
    files = {RUN_ID_FILE: run_id, JOB_KEY_FILE: key}
    for d in checkpoint_dirs:
        d = Path(d)
        d.mkdir(parents=True, exist_ok=True)
        for name, value in files.items():
            if not value:
                continue
            tmp = d / f".tmp-{name}.{os.getpid()}"
            tmp.write_text(value + "\n")
            os.replace(tmp, d / name)


def checkpoint_dirs(callbacks: list[Any]) -> list[str]:
    """The distinct ``dirpath`` of the ``ModelCheckpoint`` callbacks."""
    dirs = [c.dirpath for c in callbacks if isinstance(c, ModelCheckpoint) and c.dirpath]
    return list(dict.fromkeys(dirs))
