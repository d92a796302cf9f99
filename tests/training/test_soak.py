"""Soaks (slow): 20 cycles of start / SIGKILL at a random step / ``ckpt_path=last`` end with an
uninterrupted run's weights; a two-job multirun killed mid-epoch and relaunched with
``ckpt_path=last``: each job resumes its own checkpoint and MLflow run (issue 15, part 1)."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import time
from pathlib import Path

import pytest
import torch
import yaml

from tests.helpers import BIN, app_env, fast_overrides, mlflow_runs, run_app

STEPS_PER_EPOCH = 2  # the smoke cache's 2 train keyframe clips, batch size 1


def _overrides(data_dir: Path, experiment: str, epochs: int) -> list[str]:
    """Step checkpoints every step; no validation or sanity check (each cycle starts fast)."""
    return [
        *fast_overrides(data_dir),
        f"logger.experiment_name={experiment}",
        f"trainer.max_epochs={epochs}",
        "trainer.limit_train_batches=null",
        "trainer.check_val_every_n_epoch=1000",
        "+trainer.num_sanity_val_steps=0",
        "data.train_clips=keyframes",
        "trainer.deterministic=true",
        "seed=7",
        "callbacks.step_checkpoint.every_n_train_steps=1",
    ]


def _load(path: Path) -> dict:
    return torch.load(path, map_location="cpu", weights_only=True)


def _newest_step(root: Path) -> tuple[Path | None, int]:
    found = sorted(root.rglob("last.ckpt"), key=lambda p: p.stat().st_mtime_ns)
    if not found:
        return None, -1
    try:
        return found[-1], int(_load(found[-1])["global_step"])
    except Exception:  # noqa: BLE001 - replaced while read; the next poll reads it whole
        return found[-1], -1


def _assert_same_weights(a: dict, b: dict) -> None:
    assert a["global_step"] == b["global_step"]
    assert a["state_dict"].keys() == b["state_dict"].keys()
    for key, value in a["state_dict"].items():
        torch.testing.assert_close(b["state_dict"][key], value, rtol=0, atol=1e-6, msg=key)


@pytest.mark.slow  # 22 training processes, 20 of them killed
def test_twenty_kills_at_random_steps_end_with_the_uninterrupted_weights(smoke_data, tmp_path):
    epochs, cycles = 30, 20
    overrides = _overrides(smoke_data, "soak", epochs)
    whole, broken = tmp_path / "whole", tmp_path / "broken"
    proc = run_app("motionnet-train", whole, *overrides)
    assert proc.returncode == 0, proc.stderr[-3000:]

    rng = random.Random(20)
    runs = broken / "runs" / "train"
    for cycle in range(cycles):
        _, step = _newest_step(runs)
        target = step + rng.randint(1, 2)
        proc = subprocess.Popen(
            [str(BIN / "motionnet-train"), *overrides, "ckpt_path=last"],
            env=app_env(broken),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        deadline = time.monotonic() + 240
        while proc.poll() is None and time.monotonic() < deadline:
            if _newest_step(runs)[1] >= target:
                time.sleep(rng.uniform(0.0, 0.3))  # somewhere in the next step
                break
            time.sleep(0.02)
        assert proc.poll() is None, f"cycle {cycle}: the run ended before its kill"
        proc.send_signal(signal.SIGKILL)
        proc.wait(30)
    _, step = _newest_step(runs)
    assert cycles <= step < epochs * STEPS_PER_EPOCH, step

    proc = run_app("motionnet-train", broken, *overrides, "ckpt_path=last")
    assert proc.returncode == 0, proc.stderr[-3000:]
    final, _ = _newest_step(runs)
    want, _ = _newest_step(whole / "runs" / "train")
    _assert_same_weights(_load(want), _load(final))
    client, (run,) = mlflow_runs(broken, "soak")  # one run, continued by every cycle
    assert run.info.status == "FINISHED"
    steps = {m.step for m in client.get_metric_history(run.info.run_id, "train/loss")}
    assert steps == set(range(epochs * STEPS_PER_EPOCH))


def _jobs(home: Path) -> dict[str, Path]:
    """``{seed override: checkpoint folder}`` of the newest multirun's jobs under ``home``."""
    sweeps = sorted((home / "runs" / "train_multirun").iterdir())
    out = {}
    for job in sorted(p for p in sweeps[-1].iterdir() if (p / ".hydra").is_dir()):
        overrides = yaml.safe_load((job / ".hydra" / "overrides.yaml").read_text())
        (seed,) = [o for o in overrides if o.startswith("seed=")]
        out[seed] = job / "checkpoints"
    return out


def _multirun(home: Path, overrides: list[str]) -> subprocess.Popen:
    return subprocess.Popen(
        [str(BIN / "motionnet-train"), "-m", *overrides, "seed=1,2", "hydra/launcher=joblib"],
        env=app_env(home),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # its joblib workers die with it
    )


@pytest.mark.slow  # three two-job multiruns, one killed
def test_a_killed_multirun_relaunched_resumes_each_job_into_its_own_run(smoke_data, tmp_path):
    epochs = 4
    overrides = [o for o in _overrides(smoke_data, "multirun-resume", epochs) if o != "seed=7"]
    whole, broken = tmp_path / "whole", tmp_path / "broken"
    proc = _multirun(whole, overrides)
    _, err = proc.communicate(timeout=900)
    assert proc.returncode == 0, err[-3000:]

    proc = _multirun(broken, overrides)
    total = epochs * STEPS_PER_EPOCH
    try:
        deadline = time.monotonic() + 400
        while proc.poll() is None and time.monotonic() < deadline:
            steps = [_newest_step(d)[1] for d in (broken / "runs").glob("train_multirun/*/*/")]
            if (
                len(steps) == 2
                and all(1 <= s < total - 1 for s in steps)
                and any(s % STEPS_PER_EPOCH for s in steps)
            ):
                break
            time.sleep(0.02)
        assert proc.poll() is None, proc.stderr.read()[-3000:]
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(30)
    killed = _jobs(broken)
    left = {seed: _load(d / "last.ckpt")["global_step"] for seed, d in killed.items()}
    assert all(1 <= s < total for s in left.values()), left
    run_ids = {seed: (d / "mlflow_run_id.txt").read_text().strip() for seed, d in killed.items()}
    assert len(set(run_ids.values())) == 2

    time.sleep(1.1)  # the relaunch gets its own sweep folder (named by the second)
    proc = _multirun(broken, [*overrides, "ckpt_path=last"])
    _, err = proc.communicate(timeout=900)
    assert proc.returncode == 0, err[-3000:]
    resumed, wanted = _jobs(broken), _jobs(whole)
    for seed, d in killed.items():
        log = "".join(p.read_text() for p in resumed[seed].parent.glob("*.log"))
        assert f"resuming from {d / 'last.ckpt'} (MLflow run {run_ids[seed]})" in log, log[-3000:]
    client, runs = mlflow_runs(broken, "multirun-resume")
    status = {r.info.run_id: r.info.status for r in runs}
    for seed, d in resumed.items():
        assert (d / "mlflow_run_id.txt").read_text().strip() == run_ids[seed]  # its own run
        assert status[run_ids[seed]] == "FINISHED"
        _assert_same_weights(_load(wanted[seed] / "last.ckpt"), _load(d / "last.ckpt"))
    children = [r for r in runs if r.data.tags.get("sweep") != "parent"]
    assert sorted(r.info.run_id for r in children) == sorted(run_ids.values())
