"""Fault tolerance of training: atomic checkpoints, exact resume, non-finite losses, MLflow runs.

- ``AtomicModelCheckpoint``: Lightning's ``ModelCheckpoint`` whose files are written to a temp
  name and ``os.replace``d, so a kill -9 leaves the previous checkpoint whole, never half of one.
- ``ResumableDataLoader`` / ``ResumableRandomSampler``: the shuffle order of epoch ``e`` is a
  function of ``(seed, e)`` and the loader's state (epoch, batches served) goes into the
  checkpoint, so a run resumed mid-epoch sees the same batches as an uninterrupted one.
- ``NonFiniteLossGuard``: a NaN/inf loss is reported with the batch's clip ids and the step is
  skipped (no weight update) or the run stopped (``policy: skip | stop``), never silently applied.
- ``resolve_resume``: ``ckpt_path=last`` -> the newest ``checkpoints/last.ckpt`` of an earlier run
  of the same job, with the MLflow run id stored beside it (``mlflow_run_id.txt``).
- ``prepare_tracking_store`` / ``record_failure``: one SQLite MLflow store shared by the jobs of
  a multirun (busy timeout, store and experiment created under a file lock), and a job that
  raises is recorded as FAILED with its error.
"""

from __future__ import annotations

import contextlib
import logging
import os
import random
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import torch
from lightning.pytorch.callbacks import Callback, ModelCheckpoint
from torch.utils.data import DataLoader, Sampler

log = logging.getLogger(__name__)

RUN_ID_FILE = "mlflow_run_id.txt"
JOB_KEY_FILE = "job_key.txt"  # beside the checkpoints: which job (task + overrides) wrote them
# Overrides that say how to start a job, not which job it is.
_NOT_IDENTITY = ("ckpt_path=", "train=", "test=", "hydra.", "hydra/")
LAST_NAME = "last.ckpt"
SQLITE_TIMEOUT_S = 60


class NonFiniteLossError(RuntimeError):
    """A training loss that is NaN or inf under ``policy: stop`` (or too many in a row)."""


# ------------------------------------------------------------------------ atomic checkpoints
def _fsync_dir(directory: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


class AtomicModelCheckpoint(ModelCheckpoint):
    """``ModelCheckpoint`` writing each file atomically (temp file in the same folder, fsync,
    ``os.replace``). Same arguments; ``every_n_train_steps=N`` gives step checkpoints."""

    def _save_checkpoint(self, trainer: Any, filepath: str) -> None:
        target = Path(filepath)
        if type(self._fs).__name__ != "LocalFileSystem":
            super()._save_checkpoint(trainer, filepath)  # remote stores: their own semantics
            return
        tmp = target.with_name(f".tmp-{target.name}.{os.getpid()}")
        trainer.save_checkpoint(str(tmp), self.save_weights_only)
        if trainer.is_global_zero:
            with open(tmp, "rb+") as f:
                os.fsync(f.fileno())
            os.replace(tmp, target)
            _fsync_dir(target.parent)
        self._last_global_step_saved = trainer.global_step
        self._last_checkpoint_saved = filepath
        if trainer.is_global_zero:
            for logger in trainer.loggers:
                logger.after_save_checkpoint(self)


# ------------------------------------------------------------------------- exact resume
def default_seed() -> int:
    """The run's seed as ``lightning.seed_everything`` left it (``PL_GLOBAL_SEED``), else 0."""
    return int(os.environ.get("PL_GLOBAL_SEED", 0))


class ResumableRandomSampler(Sampler[int]):
    """A random permutation per epoch, ``torch.randperm`` under the seed ``seed + epoch``.

    Lightning calls ``set_epoch`` every epoch. ``resume(epoch, skip)`` makes the next iteration
    of that epoch start at position ``skip`` of its permutation (the items already served).
    """

    def __init__(self, data_source: Any, seed: int | None = None) -> None:
        self.data_source = data_source
        self.seed = default_seed() if seed is None else int(seed)
        self.epoch = 0
        self._resume: tuple[int, int] | None = None

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def resume(self, epoch: int, skip: int) -> None:
        self.epoch = int(epoch)
        self._resume = (int(epoch), int(skip))

    def __len__(self) -> int:
        return len(self.data_source)

    def __iter__(self) -> Iterator[int]:
        g = torch.Generator().manual_seed(self.seed + self.epoch)
        order = torch.randperm(len(self.data_source), generator=g).tolist()
        skip = 0
        if self._resume is not None and self._resume[0] == self.epoch:
            skip = self._resume[1]
        self._resume = None
        yield from order[skip:]


class ResumableDataLoader(DataLoader):
    """A shuffling ``DataLoader`` whose position survives a checkpoint (Lightning's stateful
    loader protocol: ``state_dict`` is saved with the loops, ``load_state_dict`` on resume).

    Counts the batches it handed out in the current epoch, so workers' prefetching does not
    shift the resume point. Takes ``DataLoader``'s arguments, without ``shuffle``/``sampler``.
    """

    def __init__(self, dataset: Any, *args: Any, seed: int | None = None, **kwargs: Any) -> None:
        kwargs.pop("shuffle", None)
        kwargs.setdefault("sampler", ResumableRandomSampler(dataset, seed))
        super().__init__(dataset, *args, **kwargs)
        self._served = 0

    def __iter__(self) -> Iterator[Any]:
        base = super().__iter__()
        sampler = self.sampler

        def counted() -> Iterator[Any]:
            resume = getattr(sampler, "_resume", None)
            same_epoch = resume is not None and resume[0] == getattr(sampler, "epoch", None)
            start = resume[1] // max(self.batch_size or 1, 1) if same_epoch else 0
            self._served = start
            for batch in base:
                self._served += 1
                yield batch

        return counted()

    def state_dict(self) -> dict[str, int]:
        return {"epoch": int(getattr(self.sampler, "epoch", 0)), "batches": int(self._served)}

    def load_state_dict(self, state: dict[str, int]) -> None:
        if isinstance(self.sampler, ResumableRandomSampler):
            self.sampler.resume(state["epoch"], state["batches"] * (self.batch_size or 1))
        self._served = int(state["batches"])


class RNGStateCallback(Callback):
    """Saves the torch and Python RNG states with each checkpoint and restores them on resume,
    so whatever draws random numbers after a resume (dropout, augmentation) draws the same."""

    def state_dict(self) -> dict[str, Any]:
        # random.getstate() is ints, a tuple and None/float: the weights-only loader reads it.
        state: dict[str, Any] = {"torch": torch.get_rng_state(), "python": random.getstate()}
        if torch.cuda.is_available() and torch.cuda.is_initialized():
            state["cuda"] = torch.cuda.get_rng_state_all()
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        torch.set_rng_state(state["torch"])
        version, internal, gauss = state["python"]
        random.setstate((version, tuple(internal), gauss))
        if "cuda" in state and torch.cuda.is_available():
            torch.cuda.set_rng_state_all(state["cuda"])


# ---------------------------------------------------------------------- non-finite losses
class NonFiniteLossGuard(Callback):
    """Checks every training loss; a NaN/inf one is reported with the batch's clip ids.

    ``policy="skip"``: the gradients are dropped before the optimizer step (no weight update,
    no optimizer-state update), the event is logged as a warning, counted in
    ``train/nonfinite_skipped`` and kept in ``events`` (saved in checkpoints);
    ``max_consecutive`` skips in a row stop the run. ``policy="stop"``: ``NonFiniteLossError``
    before the step is applied (the run ends FAILED; the last checkpoint is intact).

    The check reads one scalar per step from the device (the decision needs it on the host).
    """

    def __init__(self, policy: str = "skip", max_consecutive: int = 20) -> None:
        if policy not in ("skip", "stop"):
            raise ValueError(f"callbacks.nonfinite.policy={policy!r}: expected skip or stop")
        self.policy = policy
        self.max_consecutive = int(max_consecutive)
        self.events: list[dict[str, Any]] = []
        self._clip_ids: list[str] = []
        self._bad = False
        self._consecutive = 0

    @staticmethod
    def _ids(batch: Any) -> list[str]:
        if not isinstance(batch, dict):
            return []
        ids = [str(c) for c in batch.get("clip_id", [])]
        pair = batch.get("pair")
        if isinstance(pair, dict):
            ids += [f"{c} (pair)" for c in pair.get("clip_id", [])]
        return ids

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx) -> None:
        self._clip_ids += self._ids(batch)

    def on_before_backward(self, trainer, pl_module, loss: torch.Tensor) -> None:
        if not bool(torch.isfinite(loss.detach()).all()):
            self._bad = True
            self._loss = float(loss.detach().float().sum())

    def on_before_optimizer_step(self, trainer, pl_module, optimizer) -> None:
        if not self._bad:
            self._consecutive = 0
            self._clip_ids = []
            return
        event = {
            "step": int(trainer.global_step),
            "epoch": int(trainer.current_epoch),
            "loss": str(self._loss),
            "clip_ids": list(self._clip_ids),
        }
        self._bad, self._clip_ids = False, []
        self.events.append(event)
        self._consecutive += 1
        message = (
            f"non-finite training loss {event['loss']} at step {event['step']} (epoch "
            f"{event['epoch']}), batch clips: {', '.join(event['clip_ids']) or '<no clip ids>'}"
        )
        if self.policy == "stop" or self._consecutive > self.max_consecutive:
            why = "policy=stop" if self.policy == "stop" else f"{self._consecutive} in a row"
            raise NonFiniteLossError(f"{message}; stopping ({why}), the step was not applied")
        log.warning("%s; step skipped (callbacks.nonfinite.policy=skip)", message)
        for group in optimizer.param_groups:
            for p in group["params"]:
                p.grad = None

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        if self.events:
            pl_module.log("train/nonfinite_skipped", float(len(self.events)), batch_size=1)

    def state_dict(self) -> dict[str, Any]:
        return {"events": [dict(e) for e in self.events]}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.events = [dict(e) for e in state.get("events", [])]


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
    from motionnet_pl.utils.tracking import job_overrides

    return job_key(str(cfg.get("task_name")), job_overrides())


def resolve_resume(cfg: Any) -> tuple[str | None, str | None]:
    """``(checkpoint path, MLflow run id)`` for ``cfg.ckpt_path``.

    ``last``: the newest ``last.ckpt`` under ``paths.run_dir/<task_name>/`` written by this
    same job (``job_key``: the same task and overrides; in a multirun the same job, not the
    newest file of the sweep); None, with a warning, when there is none (a first start). A
    folder: the newest ``last.ckpt`` below it; a file: that file. The run id is read from
    ``mlflow_run_id.txt`` beside the checkpoint, when present.
    """
    value = cfg.get("ckpt_path")
    if value in (None, ""):
        return None, None
    out_dir = cfg.paths.get("output_dir")
    if str(value) == "last":
        search = Path(cfg.paths.run_dir) / str(cfg.task_name)
        path = find_last_checkpoint(search, exclude=out_dir, key=current_job_key(cfg))
        if path is None:
            log.warning(
                "ckpt_path=last: no last.ckpt of this job (task and overrides) under %s yet; "
                "starting from scratch",
                search,
            )
            return None, None
    else:
        path = find_last_checkpoint(value)
        if path is None:
            raise FileNotFoundError(f"ckpt_path={value}: no such checkpoint file or folder")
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


# --------------------------------------------------------------------------------- MLflow
def sqlite_uri_with_timeout(uri: str, timeout_s: int = SQLITE_TIMEOUT_S) -> str:
    """``sqlite:///x.db`` -> ``sqlite:///x.db?timeout=60``: writers wait for a lock held by
    another job instead of failing with 'database is locked'."""
    if not uri.startswith("sqlite:///") or "timeout=" in uri:
        return uri
    return f"{uri}{'&' if '?' in uri else '?'}timeout={timeout_s}"


def sqlite_path(uri: str) -> Path | None:
    if not uri.startswith("sqlite:///"):
        return None
    return Path(uri[len("sqlite:///") :].split("?", 1)[0])


def prepare_tracking_store(
    uri: str, experiment_name: str | None = None, artifact_location: str | None = None
) -> str:
    """Create the store (schema migrations) and the experiment once, under a file lock, so
    jobs starting together do not race; returns the URI to use (SQLite: with a busy timeout)."""
    db = sqlite_path(uri)
    if db is None:
        return uri
    uri = sqlite_uri_with_timeout(uri)
    from mlflow.tracking import MlflowClient

    from motionnet_pl.utils.locks import file_lock

    with file_lock(db.with_name(db.name + ".lock"), f"the MLflow store {db}"):
        client = MlflowClient(tracking_uri=uri)
        if experiment_name and client.get_experiment_by_name(experiment_name) is None:
            client.create_experiment(experiment_name, artifact_location=artifact_location)
    return uri


def record_failure(logger: Any, err: BaseException) -> None:
    """Mark the logger's MLflow run FAILED with the error as tag ``error`` (best effort: the
    original error is what the user must see)."""
    if logger is None or not hasattr(logger, "experiment"):
        return
    try:
        client, run_id = logger.experiment, logger.run_id
        text = f"{type(err).__name__}: {err}"
        client.set_tag(run_id, "error", text[:5000])
        client.set_terminated(run_id, "FAILED")
    except Exception as e:  # noqa: BLE001 - never hide the job's own error
        log.warning("could not record the failure in MLflow: %s", e)


def log_params_resumed(logger: Any, params: dict[str, Any]) -> None:
    """On a resumed run, log only params the run lacks (MLflow refuses changed values); those
    that changed (``ckpt_path``, output folder, ...) are kept as ``resumed.<key>`` tags."""
    client, run_id = logger.experiment, logger.run_id
    have = client.get_run(run_id).data.params
    new = {k: v for k, v in params.items() if k not in have}
    if new:
        logger.log_hyperparams(new)
    for k, v in params.items():
        if k in have and have[k] != str(v):
            client.set_tag(run_id, f"resumed.{k}"[:250], str(v)[:5000])


class ResumedRunLogger:
    """A view of an MLflow logger on a resumed run: ``log_hyperparams`` goes through
    ``log_params_resumed``; everything else is the logger's."""

    def __init__(self, logger: Any) -> None:
        self._logger = logger

    def log_hyperparams(self, params: dict[str, Any]) -> None:
        log_params_resumed(self._logger, params)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._logger, name)
