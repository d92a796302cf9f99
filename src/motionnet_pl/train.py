"""`motionnet-train`: the Hydra training app (fit, then test, then the paper-style table)."""

from __future__ import annotations

import logging
import sys
from typing import Any

from omegaconf import DictConfig

from motionnet_pl.apps import run_hydra_app
from motionnet_pl.builders import build_loggers, fit_and_test, print_config, validate_job_config
from motionnet_pl.errors import ConfigError
from motionnet_pl.utils.moved import moved_names

log = logging.getLogger(__name__)


def train(cfg: DictConfig) -> dict[str, Any]:
    """Validate the config, print it, resolve a resume (or ``init_from``), open the loggers;
    then ``fit_and_test``.

    An error after the MLflow run is open marks it FAILED with the error (then propagates).
    SIGTERM or SIGINT stop at a batch end with a resumable ``last.ckpt``, mark the run KILLED
    (tag ``killed_by``) and exit 143 or 130 (``training.signals``). The process's
    ``MLFLOW_TRACKING_URI`` is left as it was (``tracking_env_kept``).
    """
    from motionnet_pl.tracking.store import tracking_env_kept
    from motionnet_pl.training.signals import signal_handlers

    with tracking_env_kept(), signal_handlers():
        return _train(cfg)


def apply_process_settings(cfg: DictConfig) -> None:
    """What the training process sets for itself: ``speed.keep_freed_memory`` tells glibc to
    keep freed memory (``utils.malloc``: a training step otherwise page-faults in its buffers
    every time; BENCHMARKS.md). A C library other than glibc gets a warning and nothing."""
    if not (cfg.get("speed") or {}).get("keep_freed_memory", False):
        return
    from motionnet_pl.utils.malloc import keep_freed_memory

    if not keep_freed_memory():
        log.warning("speed.keep_freed_memory: not applied (the C library is not glibc)")


def _train(cfg: DictConfig) -> dict[str, Any]:
    from motionnet_pl.tracking.runs import record_failure, record_kill
    from motionnet_pl.training import signals
    from motionnet_pl.training.checkpointing import resolve_resume
    from motionnet_pl.training.precision import resolve_precision
    from motionnet_pl.training.resume import resolve_init

    validate_job_config(cfg)  # before any run is opened or file written
    resolve_precision(cfg)  # speed.precision=auto: what this machine runs fast
    print_config(cfg)
    apply_process_settings(cfg)
    ckpt_path = run_id = weights = source = None
    init_from = cfg.get("init_from") not in (None, "")
    if init_from and (str(cfg.get("ckpt_path")) != "last" or not cfg.get("train", True)):
        # A new run from another run's weights: fresh optimizer, scheduler and epoch.
        weights, source = resolve_init(cfg)
    elif cfg.get("train", True):
        ckpt_path, run_id = resolve_resume(cfg)
        if ckpt_path is None and init_from:  # `init_from=X ckpt_path=last`, a first start
            weights, source = resolve_init(cfg)
    else:
        # Nothing to train: ckpt_path holds the weights to test, in a new run that names the
        # run they came from (never written into that run).
        ckpt_path = run_id = None
        weights, source = resolve_resume(cfg)
    loggers, mlflow = build_loggers(cfg, run_id=run_id)
    try:
        if mlflow is not None and weights:
            tags = {"source_run_id": source, "source_checkpoint": weights}
            for key, value in tags.items():
                if value:
                    mlflow.experiment.set_tag(mlflow.run_id, key, value)
        return fit_and_test(cfg, loggers, ckpt_path, resumed=run_id is not None, weights=weights)
    except BaseException as err:
        signum = signals.received()
        if signum is not None:
            record_kill(mlflow, signals.killed_tags(signum))
            print(signals.stop_message(signum), file=sys.stderr, flush=True)
            raise signals.SignalExit(signum) from None
        if isinstance(err, Exception):
            record_failure(mlflow, err)
        raise


def optimized_value(results: dict[str, Any], metric: str | None) -> float | None:
    """The value a sweeper optimizes: ``results[metric]``; a key that is not there is an error
    naming the keys there are."""
    if not metric:
        return None
    if metric not in results:
        keys = sorted(k for k, v in results.items() if isinstance(v, int | float))
        raise ConfigError(
            f"config optimized_metric={metric!r}: not a result of this run; available: "
            + ", ".join(keys)
        )
    return float(results[metric])


def task(cfg: DictConfig) -> float | None:
    """One job of ``motionnet-train``: ``train``, returning the value a sweeper optimizes."""
    return optimized_value(train(cfg), cfg.get("optimized_metric"))


def main() -> None:
    """``motionnet-train``: errors about the command line or the config are one line, exit 2."""
    run_hydra_app(task, "train")


# Names that lived here before the redesign (one release, with a DeprecationWarning).
__getattr__ = moved_names(__name__)


if __name__ == "__main__":
    main()
