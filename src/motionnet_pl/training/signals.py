"""SIGTERM and SIGINT: stop at the next batch end with a resumable ``last.ckpt``, then exit
``128 + signal`` (143, 130) with the MLflow run KILLED and tagged with the signal.

``signal_handlers()`` (around a job) catches the two signals; while a trainer runs
(``SignalCheckpoint`` attaches it) a signal only raises Lightning's stop flag, so the step in
flight finishes and Lightning stops at the batch boundary (its ``SIGTERMException``); the
callback first saves the state there. Outside the trainer's loops the job stops at once. A
second signal stops at once too. SLURM's requeue signal (``SIGUSR1``) is Lightning's own
(``SLURMEnvironment(auto_requeue=True)``) and is left to it.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from lightning.pytorch.callbacks import Callback

log = logging.getLogger(__name__)

STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)


class SignalExit(SystemExit):
    """The job stopped by a signal: exit status ``128 + signum``."""

    def __init__(self, signum: int) -> None:
        super().__init__(128 + int(signum))
        self.signum = int(signum)


class _State:
    signum: int | None = None
    trainer: Any = None
    saved: str | None = None


_STATE = _State()


def received() -> int | None:
    """The stop signal this job received, or None."""
    return _STATE.signum


def signal_name(signum: int) -> str:
    return signal.Signals(signum).name


def _handler(signum: int, frame: Any) -> None:
    first = _STATE.signum is None
    _STATE.signum = _STATE.signum or signum
    trainer = _STATE.trainer
    if first and trainer is not None:
        log.warning(
            "%s: stopping at the end of this batch (a second signal stops at once)",
            signal_name(signum),
        )
        trainer._signal_connector.received_sigterm = True  # Lightning stops at the boundary
        return
    raise SignalExit(_STATE.signum)


@contextlib.contextmanager
def signal_handlers() -> Iterator[None]:
    """Catch SIGTERM and SIGINT for the block (main thread only; elsewhere a no-op), then put
    back the handlers there were."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    _STATE.signum, _STATE.trainer, _STATE.saved = None, None, None
    before = {s: signal.getsignal(s) for s in STOP_SIGNALS}
    for s in STOP_SIGNALS:
        signal.signal(s, _handler)
    try:
        yield
    finally:
        for s, h in before.items():
            signal.signal(s, h)
        _STATE.trainer = None


def save_last(trainer: Any) -> list[str]:
    """Write the trainer's state as ``last.ckpt`` (atomically) in every folder of a
    checkpoint callback that keeps one (``save_last``); returns the paths written."""
    from lightning.pytorch.callbacks import ModelCheckpoint

    from motionnet_pl.training.checkpointing import LAST_NAME, atomic_save

    dirs = [
        c.dirpath
        for c in trainer.callbacks
        if isinstance(c, ModelCheckpoint) and c.dirpath and c.save_last
    ]
    paths = []
    for d in dict.fromkeys(dirs):
        target = Path(d) / LAST_NAME
        target.parent.mkdir(parents=True, exist_ok=True)
        atomic_save(trainer, target)
        paths.append(str(target))
    return paths


class SignalCheckpoint(Callback):
    """While fitting or testing, a SIGTERM or SIGINT (caught by ``signal_handlers``) stops at
    the next batch end; in training the state there is first saved as ``last.ckpt``, so
    ``ckpt_path=last`` resumes exactly there. Without ``signal_handlers`` it does nothing."""

    def _attach(self, trainer: Any) -> None:
        _STATE.trainer = trainer
        if _STATE.signum is not None:  # arrived before the loops: stop now
            trainer._signal_connector.received_sigterm = True

    def _detach(self) -> None:
        _STATE.trainer = None
        if _STATE.signum is not None:
            raise SignalExit(_STATE.signum)

    def _save(self, trainer: Any) -> None:
        if _STATE.signum is None or _STATE.saved is not None:
            return
        paths = save_last(trainer)
        _STATE.saved = paths[0] if paths else ""
        if trainer.is_global_zero:
            log.warning(
                "%s: saved %s at step %d; resume with ckpt_path=last",
                signal_name(_STATE.signum),
                ", ".join(paths) or "no checkpoint (no checkpoint callback keeps last.ckpt)",
                trainer.global_step,
            )

    def on_fit_start(self, trainer, pl_module) -> None:
        self._attach(trainer)

    def on_test_start(self, trainer, pl_module) -> None:
        self._attach(trainer)

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        self._save(trainer)

    def on_exception(self, trainer, pl_module, exception: BaseException) -> None:
        # Stopped in a validation loop of fit (Lightning resumes mid-evaluation): save there.
        if trainer.state.fn == "fit" and not trainer.sanity_checking:
            self._save(trainer)
        _STATE.trainer = None

    def on_fit_end(self, trainer, pl_module) -> None:
        self._detach()

    def on_test_end(self, trainer, pl_module) -> None:
        self._detach()


def exit_status(signum: int) -> int:
    """The shell's status for a job stopped by ``signum``: 128 + its number."""
    return 128 + int(signum)


def killed_tags(signum: int) -> dict[str, str]:
    """Tags of a run stopped by ``signum``: the signal, the checkpoint left, the process."""
    tags = {"killed_by": signal_name(signum), "killed_pid": str(os.getpid())}
    if _STATE.saved:
        tags["killed_checkpoint"] = _STATE.saved
    return tags


def stop_message(signum: int) -> str:
    """The job's last line after a stop signal: what was kept and how to go on."""
    kept = f"checkpoint {_STATE.saved} saved" if _STATE.saved else "the last checkpoint kept"
    return (
        f"stopped by {signal_name(signum)} (exit {exit_status(signum)}): {kept}; "
        "rerun with ckpt_path=last to resume"
    )
