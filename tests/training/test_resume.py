"""Kill -9 mid-epoch, resume with ckpt_path=last: the same weights, metrics and MLflow run."""

from __future__ import annotations

import signal
import subprocess
import time
from pathlib import Path

import pytest
import torch
from mlflow.tracking import MlflowClient

from tests.helpers import BIN, app_env, fast_overrides, run_app

EXPERIMENT = "fault-resume"
STEPS_PER_EPOCH = 2  # the smoke cache's 2 train keyframe clips, batch size 1


def _overrides(data_dir: Path) -> list[str]:
    return [
        *fast_overrides(data_dir),
        f"logger.experiment_name={EXPERIMENT}",
        "trainer.max_epochs=2",
        "trainer.limit_train_batches=null",
        "data.train_clips=keyframes",
        "trainer.deterministic=true",
        "seed=7",
        "callbacks.step_checkpoint.every_n_train_steps=1",
    ]


def _last(home: Path) -> list[Path]:
    return sorted((home / "runs" / "train").glob("*/checkpoints/last.ckpt"))


def _load(path: Path) -> dict:
    return torch.load(path, map_location="cpu", weights_only=True)


def _runs(home: Path):
    client = MlflowClient(tracking_uri=f"sqlite:///{home}/runs/mlflow.db")
    exp = client.get_experiment_by_name(EXPERIMENT)
    return client, client.search_runs([exp.experiment_id])


def _final_metrics(client: MlflowClient, run_id: str) -> dict[str, float]:
    out = {}
    for key in ("train/loss", "val/loss", "val/oa"):
        history = client.get_metric_history(run_id, key)
        out[key] = max(history, key=lambda m: (m.step, m.timestamp)).value
    return out


def _kill_after_odd_step(home: Path, overrides: list[str]) -> int:
    """Start training, SIGKILL it as soon as a mid-epoch step checkpoint exists."""
    proc = subprocess.Popen(
        [str(BIN / "motionnet-train"), *overrides],
        env=app_env(home),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    deadline = time.monotonic() + 240
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            ckpts = _last(home)
            if ckpts:
                try:
                    step = _load(ckpts[0])["global_step"]
                except Exception:  # noqa: BLE001 - can only be a non-atomic write: fails below
                    step = None
                if step is not None and step % STEPS_PER_EPOCH == 1:
                    proc.send_signal(signal.SIGKILL)
                    proc.wait(30)
                    return proc.returncode
            time.sleep(0.02)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(30)
    raise AssertionError(f"no mid-epoch checkpoint appeared: {proc.stderr.read()[-2000:]}")


@pytest.mark.slow  # three training processes, one killed
def test_kill_mid_epoch_then_resume_equals_an_uninterrupted_run(smoke_data, tmp_path):
    whole, broken = tmp_path / "whole", tmp_path / "broken"
    proc = run_app("motionnet-train", whole, *_overrides(smoke_data))
    assert proc.returncode == 0, proc.stderr[-3000:]

    assert _kill_after_odd_step(broken, _overrides(smoke_data)) == -signal.SIGKILL
    (killed_ckpt,) = _last(broken)
    killed = _load(killed_ckpt)
    assert killed["global_step"] % STEPS_PER_EPOCH == 1, "kill was not mid-epoch"
    assert killed["global_step"] < 2 * STEPS_PER_EPOCH
    first_id = (killed_ckpt.parent / "mlflow_run_id.txt").read_text().strip()

    proc = run_app("motionnet-train", broken, *_overrides(smoke_data), "ckpt_path=last")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert str(killed_ckpt) in proc.stderr  # it said what it resumed from

    a = _load(_last(whole)[0])
    b = _load(max(_last(broken), key=lambda p: p.stat().st_mtime_ns))
    assert a["global_step"] == b["global_step"] == 2 * STEPS_PER_EPOCH
    assert a["state_dict"].keys() == b["state_dict"].keys()
    for key, value in a["state_dict"].items():
        torch.testing.assert_close(b["state_dict"][key], value, rtol=0, atol=1e-6, msg=key)

    # One MLflow run for the broken job (continued, not a new one), FINISHED, same metrics.
    client, runs = _runs(broken)
    assert [r.info.run_id for r in runs] == [first_id]
    assert runs[0].info.status == "FINISHED"
    client_a, runs_a = _runs(whole)
    got, want = _final_metrics(client, first_id), _final_metrics(client_a, runs_a[0].info.run_id)
    for key, value in want.items():
        assert abs(got[key] - value) <= 1e-6 * max(1.0, abs(value)), (key, got[key], value)
    steps = [m.step for m in client.get_metric_history(first_id, "train/loss")]
    assert max(steps) == 2 * STEPS_PER_EPOCH - 1  # logged through the last step of epoch 2
