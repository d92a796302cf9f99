"""SIGTERM and SIGINT: a resumable ``last.ckpt`` at the batch end, the MLflow run KILLED with
the signal as tag, exit 143 / 130; ``ckpt_path=last`` then ends with an uninterrupted run's
weights."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import pytest
import torch
from lightning.pytorch.callbacks import Callback

from motionnet_pl import train as train_app
from tests.helpers import BIN, app_env, fast_overrides, mlflow_runs, run_app, run_main

EXPERIMENT = "signals"


class SendSignal(Callback):
    """Sends ``signum`` to this process when global step ``at_step`` starts (test only)."""

    def __init__(self, signum: int, at_step: int) -> None:
        self.signum, self.at_step, self.sent = int(signum), int(at_step), False

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx) -> None:
        if trainer.global_step == self.at_step and not self.sent:
            self.sent = True
            os.kill(os.getpid(), self.signum)


def _overrides(data_dir: Path, epochs: int = 2, experiment: str = EXPERIMENT) -> list[str]:
    return [
        *fast_overrides(data_dir),
        f"logger.experiment_name={experiment}",
        f"trainer.max_epochs={epochs}",
        "trainer.limit_train_batches=null",
        "data.train_clips=keyframes",  # 2 steps per epoch
        "trainer.deterministic=true",
        "seed=7",
    ]


def _mtime(path: Path) -> int:
    return path.stat().st_mtime_ns


def _load(path: Path) -> dict:
    return torch.load(path, map_location="cpu", weights_only=True)


@pytest.mark.xdist_group("smoke_home")
@pytest.mark.parametrize(
    "signum", [signal.SIGTERM, pytest.param(signal.SIGINT, marks=pytest.mark.slow)]
)
def test_a_signal_mid_epoch_leaves_a_checkpoint_a_killed_run_and_exit_128_plus_n(
    home, smoke_data, tmp_path, monkeypatch, capsys, signum
):
    out = tmp_path / "job"
    experiment = f"{EXPERIMENT}-{signum.name}"
    argv = [
        "motionnet-train",
        *_overrides(smoke_data, experiment=experiment),
        "callbacks.step_checkpoint.every_n_train_steps=1000",  # only the signal's checkpoint
        f"paths.output_dir={out}",
        "+callbacks.send._target_=tests.training.test_signals.SendSignal",
        f"+callbacks.send.signum={int(signum)}",
        "+callbacks.send.at_step=2",  # the first batch of the second epoch
    ]
    before = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT)}
    code, _, err = run_main(monkeypatch, capsys, train_app.main, argv, home=home)
    assert code == 128 + signum, err[-3000:]
    assert {s: signal.getsignal(s) for s in before} == before  # handlers put back
    last = out / "checkpoints" / "last.ckpt"
    assert _load(last)["global_step"] == 3  # saved at the end of the batch in flight
    assert f"stopped by {signum.name} (exit {128 + signum}): checkpoint {last} saved" in err
    _, (run,) = mlflow_runs(home, experiment)
    assert run.info.status == "KILLED"
    assert run.data.tags["killed_by"] == signum.name
    assert run.data.tags["killed_checkpoint"] == str(last)
    assert (out / "checkpoints" / "mlflow_run_id.txt").read_text().strip() == run.info.run_id


def _kill_after_odd_step(home: Path, overrides: list[str], signum: int) -> tuple[int, str]:
    """Start training, send ``signum`` once a mid-epoch step checkpoint exists; the exit code
    and stderr."""
    proc = subprocess.Popen(
        [str(BIN / "motionnet-train"), *overrides],
        env=app_env(home),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 240
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            for p in (home / "runs" / "train").glob("*/checkpoints/last.ckpt"):
                try:
                    step = _load(p)["global_step"]
                except Exception:  # noqa: BLE001 - only a torn write could: fails below
                    continue
                if step % 2 == 1:
                    proc.send_signal(signum)
                    _, err = proc.communicate(timeout=120)
                    return proc.returncode, err
            time.sleep(0.02)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(30)
    raise AssertionError(f"no mid-epoch checkpoint appeared: {proc.stderr.read()[-2000:]}")


@pytest.mark.slow  # three training processes, one stopped by a signal
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_signalled_subprocess_resumes_with_ckpt_path_last_to_an_uninterrupted_end(
    smoke_data, tmp_path, signum
):
    overrides = [
        *_overrides(smoke_data, epochs=3),
        "callbacks.step_checkpoint.every_n_train_steps=1",
    ]
    whole, broken = tmp_path / "whole", tmp_path / "broken"
    proc = run_app("motionnet-train", whole, *overrides)
    assert proc.returncode == 0, proc.stderr[-3000:]

    code, err = _kill_after_odd_step(broken, overrides, signum)
    assert code == 128 + signum, err[-3000:]
    (left,) = (broken / "runs" / "train").glob("*/checkpoints/last.ckpt")
    step = _load(left)["global_step"]
    assert 1 <= step < 6, step
    _, (run,) = mlflow_runs(broken, EXPERIMENT)
    assert run.info.status == "KILLED" and run.data.tags["killed_by"] == signum.name

    proc = run_app("motionnet-train", broken, *overrides, "ckpt_path=last")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert f"resuming from {left}" in proc.stdout  # the job's log
    client, (again,) = mlflow_runs(broken, EXPERIMENT)
    assert again.info.run_id == run.info.run_id and again.info.status == "FINISHED"
    a = _load(next((whole / "runs" / "train").glob("*/checkpoints/last.ckpt")))
    b = _load(max((broken / "runs" / "train").glob("*/checkpoints/last.ckpt"), key=_mtime))
    assert a["global_step"] == b["global_step"] == 6
    for key, value in a["state_dict"].items():
        torch.testing.assert_close(b["state_dict"][key], value, rtol=0, atol=1e-6, msg=key)


def test_slurms_requeue_signal_is_left_to_lightnings_auto_requeue(monkeypatch):
    """Under SLURM, Lightning's ``SLURMEnvironment(auto_requeue=True)`` handles SIGUSR1 (an HPC
    checkpoint, ``scontrol requeue``); our handlers take SIGTERM and SIGINT only."""
    import lightning as L
    from lightning.fabric.plugins.environments import SLURMEnvironment

    from motionnet_pl.training.signals import SignalCheckpoint, _handler, signal_handlers

    for key, value in {
        "SLURM_NTASKS": "1",
        "SLURM_JOB_ID": "42",
        "SLURM_JOB_NAME": "train",
    }.items():
        monkeypatch.setenv(key, value)
    usr1 = signal.getsignal(signal.SIGUSR1)
    with signal_handlers():
        assert signal.getsignal(signal.SIGUSR1) == usr1
        assert signal.getsignal(signal.SIGINT) is _handler
        trainer = L.Trainer(
            accelerator="cpu", devices=1, logger=False, callbacks=[SignalCheckpoint()]
        )
        env = trainer._accelerator_connector.cluster_environment
        assert isinstance(env, SLURMEnvironment) and env.auto_requeue
        assert env.requeue_signal == signal.SIGUSR1
        connector = trainer._signal_connector
        connector.register_signal_handlers()  # as Lightning does when fit starts
        try:
            handlers = signal.getsignal(signal.SIGUSR1).signal_handlers
            assert connector._slurm_sigusr_handler_fn in handlers
            assert _handler in signal.getsignal(signal.SIGTERM).signal_handlers  # ours too
        finally:
            connector.teardown()
    assert signal.getsignal(signal.SIGUSR1) == usr1
