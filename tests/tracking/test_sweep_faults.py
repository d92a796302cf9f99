"""A joblib multirun of 4 jobs on 2 workers shares one SQLite MLflow store; a job whose config
is refused opens no run (Hydra names it at the end, the sweep's parent run is FAILED) while the
others finish."""

from __future__ import annotations

import pytest
from mlflow.tracking import MlflowClient

from tests.helpers import fast_overrides, run_app

EXPERIMENT = "fault-multirun"


@pytest.mark.slow  # four training processes
def test_joblib_multirun_records_every_job(smoke_data, tmp_path):
    proc = run_app(
        "motionnet-train",
        tmp_path,
        "-m",
        "hydra/launcher=joblib",
        "hydra.launcher.n_jobs=2",
        *fast_overrides(smoke_data),
        f"logger.experiment_name={EXPERIMENT}",
        "trainer.limit_train_batches=1",
        # lr -1 is refused at start by the config validation: that job fails.
        "optim.optimizer.lr=0.001,0.002,-1,0.004",
        timeout=600,
    )
    assert proc.returncode != 0  # Hydra reports the failed job after the batch
    assert "optim.optimizer.lr=-1: expected a value > 0" in proc.stderr
    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path}/runs/mlflow.db")
    exp = client.get_experiment_by_name(EXPERIMENT)
    runs = client.search_runs([exp.experiment_id])
    parent_ids = {r.data.tags.get("mlflow.parentRunId") for r in runs}
    (parent,) = [r for r in runs if r.info.run_id in parent_ids]
    assert parent.info.status == "FAILED"
    runs = [r for r in runs if r.info.run_id not in parent_ids]
    by_lr = {r.data.params["optim.optimizer.lr"]: r for r in runs}
    assert sorted(by_lr) == ["0.001", "0.002", "0.004"]  # the refused job opened no run
    for lr in ("0.001", "0.002", "0.004"):
        run = by_lr[lr]
        assert run.info.status == "FINISHED"
        for key in ("train/loss", "train/loss_cls", "val/loss", "val/oa"):
            assert key in run.data.metrics, (lr, key, sorted(run.data.metrics))
