"""A store locked by another writer longer than SQLite's busy timeout: every call is retried
and every metric arrives; a real lock of 130 s during training loses nothing (slow)."""

from __future__ import annotations

import sqlite3
import subprocess
import threading
import time
from pathlib import Path

import pytest
from mlflow.entities import Metric

from motionnet_pl.tracking.retry import RetryingClient, is_lock_error
from motionnet_pl.tracking.store import prepare_tracking_store
from tests.helpers import BIN, app_env, fast_overrides, mlflow_runs


class _ShortBusyTimeout:
    """``sqlalchemy.sql`` as MLflow's session factory sees it, with its 20 s busy timeout
    turned into 0.1 s (so a test need not hold a lock for 20 s)."""

    def __init__(self, sql) -> None:
        self._sql = sql

    def text(self, clause: str, *args, **kwargs):
        clause = clause.replace("busy_timeout = 20000", "busy_timeout = 100")
        return self._sql.text(clause, *args, **kwargs)

    def __getattr__(self, name):
        return getattr(self._sql, name)


def _hold_write_lock(db: Path, seconds: float) -> threading.Thread:
    """Take SQLite's write lock on ``db`` from another connection now; release it after
    ``seconds`` (in a thread)."""
    conn = sqlite3.connect(db, isolation_level=None, check_same_thread=False)
    conn.execute("BEGIN IMMEDIATE")

    def release() -> None:
        time.sleep(seconds)
        conn.execute("COMMIT")
        conn.close()

    thread = threading.Thread(target=release, daemon=True)
    thread.start()
    return thread


def test_a_store_locked_longer_than_the_busy_timeout_loses_no_metric(tmp_path, monkeypatch):
    import mlflow.store.db.utils as db_utils
    from mlflow.tracking import MlflowClient

    monkeypatch.setattr(db_utils, "sql", _ShortBusyTimeout(db_utils.sql))
    db = tmp_path / "mlflow.db"
    uri = prepare_tracking_store(f"sqlite:///{db}", "locked")
    client = MlflowClient(tracking_uri=uri)
    run_id = client.create_run(client.get_experiment_by_name("locked").experiment_id).info.run_id

    # Without retries the lock fails the call: the lock and the short timeout are real.
    thread = _hold_write_lock(db, 1.0)
    with pytest.raises(Exception) as info:  # noqa: PT011 - MLflow's wrapper of SQLite's error
        RetryingClient(client, retry_s=0).log_metric(run_id, "m", 0.0, step=0)
    assert is_lock_error(info.value), info.value
    thread.join()

    retrying = RetryingClient(client, retry_s=60)
    thread = _hold_write_lock(db, 1.5)  # 15 times the busy timeout
    start = time.monotonic()
    for step in range(10):
        metric = Metric("train/loss", float(step), int(time.time() * 1000), step)
        retrying.log_batch(run_id, metrics=[metric])
    retrying.set_tag(run_id, "after", "lock")
    retrying.log_param(run_id, "p", "1")
    assert time.monotonic() - start >= 1.0  # the first write did wait for the lock
    thread.join()
    history = client.get_metric_history(run_id, "train/loss")
    assert sorted((m.step, m.value) for m in history) == [(s, float(s)) for s in range(10)]
    data = client.get_run(run_id).data
    assert data.tags["after"] == "lock" and data.params == {"p": "1"}


@pytest.mark.slow  # holds the store's lock for 130 s during a training run
def test_training_survives_a_store_locked_for_130_seconds(smoke_data, tmp_path):
    home = tmp_path
    db = home / "runs" / "mlflow.db"  # the app creates it (artifacts under home/runs)
    overrides = [
        *fast_overrides(smoke_data),
        "logger.experiment_name=locked-130s",
        "trainer.max_epochs=2",
        "trainer.limit_train_batches=null",
        "data.train_clips=keyframes",
    ]
    proc = subprocess.Popen(
        [str(BIN / "motionnet-train"), *overrides],
        env=app_env(home),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and proc.poll() is None:
            if list((home / "runs" / "train").glob("*/checkpoints/mlflow_run_id.txt")):
                break  # the run is open: lock the store now, in the middle of training
            time.sleep(0.05)
        thread = _hold_write_lock(db, 130.0)
        out, _ = proc.communicate(timeout=600)
        thread.join()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(30)
    assert proc.returncode == 0, out[-3000:]
    assert "the MLflow store is locked by another writer" in out  # the job's log
    client, (run,) = mlflow_runs(home, "locked-130s")
    assert run.info.status == "FINISHED"
    steps = sorted(m.step for m in client.get_metric_history(run.info.run_id, "train/loss"))
    assert steps == [0, 1, 2, 3]
    assert "val/loss" in run.data.metrics
