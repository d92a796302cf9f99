"""``motionnet-eval run_id=...``: an MLflow run's logged model, evaluated as a new run."""

from __future__ import annotations

import pytest

from motionnet_pl import eval as eval_app
from tests.helpers import mlflow_runs, run_main


def test_eval_of_a_run_equals_eval_of_its_checkpoint(home, monkeypatch, capsys):
    """The run's logged model (its config and weights from the store) gives the metrics of
    ``motionnet-eval ckpt_path=<the run's checkpoint>``; both are new runs naming the source."""
    client, runs = mlflow_runs(home, "motionnet-smoke")
    (trained,) = [r for r in runs if "train/loss" in r.data.metrics]
    job = next((home / "runs" / "train").glob("*/checkpoints/last.ckpt")).parent
    (best,) = job.glob("epoch*.ckpt")
    fast = ["baseline_static=false", "++figures=0", "print_config=false"]
    said = {}
    for source, experiment in (
        (f"run_id={trained.info.run_id}", "by_run"),
        (f"ckpt_path={best}", "by_file"),
    ):
        argv = ["motionnet-eval", source, f"logger.experiment_name={experiment}", *fast]
        code, said[experiment], err = run_main(monkeypatch, capsys, eval_app.main, argv, home=home)
        assert code == 0, err[-3000:]
    assert f"run_id={trained.info.run_id}: evaluating the logged model models:/" in said["by_run"]
    _, (by_run,) = mlflow_runs(home, "by_run")
    _, (by_file,) = mlflow_runs(home, "by_file")
    keys = [k for k in by_file.data.metrics if k.startswith("test/") and "seconds" not in k]
    assert len(keys) > 10
    for key in keys:
        assert by_run.data.metrics[key] == pytest.approx(by_file.data.metrics[key], rel=1e-6), key
    for run in (by_run, by_file):
        assert run.data.tags["source_run_id"] == trained.info.run_id
    assert by_run.data.params["data.grid.x_range"] == "[-8.0, 8.0]"  # the run's own grid


def test_a_run_that_is_not_there_or_holds_no_model_is_one_line(home, monkeypatch, capsys):
    client, _ = mlflow_runs(home, "motionnet-smoke")
    argv = ["motionnet-eval", "run_id=0123456789abcdef", "print_config=false"]
    code, _, err = run_main(monkeypatch, capsys, eval_app.main, argv, home=home)
    assert code == 2 and err.count("\n") == 1
    assert "run_id=0123456789abcdef: no such run in the MLflow store sqlite:///" in err
    bare = client.create_run(client.create_experiment("bare"), run_name="bare")
    client.set_terminated(bare.info.run_id)
    argv = ["motionnet-eval", f"run_id={bare.info.run_id}", "print_config=false"]
    code, _, err = run_main(monkeypatch, capsys, eval_app.main, argv, home=home)
    assert code == 2 and err.count("\n") == 1
    assert f"run_id={bare.info.run_id} (run 'bare'" in err
    assert "no logged model with motionnet.ckpt and no checkpoints/*.ckpt artifact" in err
