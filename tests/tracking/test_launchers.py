"""Hydra launchers as config: a joblib sweep runs; the SLURM and Ray presets compose.

submitit (SLURM) and Ray need a cluster: their tests compose the configs (the Ray plugin is not
installed here, its preset is a plain config) and check the fields a job would get.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from hydra.utils import instantiate

from tests.helpers import app_env, compose_train

BIN = Path(sys.executable).parent


@pytest.fixture
def no_cluster_env(monkeypatch):
    for name in ("SLURM_PARTITION", "RAY_ADDRESS"):
        monkeypatch.delenv(name, raising=False)


def test_slurm_preset_composes_with_the_sweeps_tracking_uri(no_cluster_env):
    cfg = compose_train(
        "hydra/launcher=slurm",
        "trainer=ddp",
        "logger.tracking_uri=http://mlflow-host:5000",
        "hydra.launcher.partition=a100",
    )
    launcher = cfg.hydra.launcher
    assert launcher._target_ == (
        "hydra_plugins.hydra_submitit_launcher.submitit_launcher.SlurmLauncher"
    )
    assert launcher.partition == "a100"
    assert launcher.timeout_min == 2880
    # One SLURM task per DDP rank, as many as the trainer's devices.
    assert launcher.gpus_per_node == launcher.tasks_per_node == cfg.trainer.devices == 8
    assert "export MLFLOW_TRACKING_URI=http://mlflow-host:5000" in list(launcher.setup)
    # Fields of the plugin's own schema stay available (the preset extends submitit_slurm).
    assert launcher.array_parallelism == 16 and launcher.submitit_folder.endswith(".submitit/%j")


def test_plugin_submitit_slurm_and_the_default_partition_compose(no_cluster_env):
    cfg = compose_train("hydra/launcher=submitit_slurm")
    assert cfg.hydra.launcher._target_.endswith("SlurmLauncher")
    cfg = compose_train("hydra/launcher=slurm")
    assert cfg.hydra.launcher.partition == "gpu"
    # Without an override the jobs log where a local run logs (the launch folder's SQLite).
    assert cfg.hydra.launcher.setup[0] == f"export MLFLOW_TRACKING_URI={cfg.logger.tracking_uri}"


def test_ray_preset_composes_without_the_plugin(no_cluster_env):
    cfg = compose_train("hydra/launcher=ray_cluster", "hydra.launcher.ray.remote.num_gpus=8")
    launcher = cfg.hydra.launcher
    assert launcher._target_ == "hydra_plugins.hydra_ray_launcher.ray_launcher.RayLauncher"
    assert launcher.ray.init.address == "auto"
    assert launcher.ray.remote.num_gpus == 8 and launcher.ray.remote.max_calls == 1


def test_an_unknown_launcher_field_is_refused(no_cluster_env):
    # The preset extends the plugin's structured schema, so typos fail at composition.
    with pytest.raises(Exception, match="partion"):
        compose_train("hydra/launcher=slurm", "hydra.launcher.partion=gpu")


@pytest.mark.slow  # two training processes
def test_joblib_sweep_runs_two_jobs_into_one_tracking_store(tmp_path):
    """``-m hydra/launcher=local seed=1,2``: two jobs in parallel processes, each a run of
    the smoke experiment, both recorded in the sweep's one MLflow store."""
    from mlflow.tracking import MlflowClient

    cfg = compose_train("experiment=smoke", f"paths.root_dir={tmp_path}", "paths.output_dir=x")
    instantiate(cfg.data, progress=False).prepare_data()  # the jobs share the data: build once
    store = f"sqlite:///{tmp_path}/sweep.db"
    client = MlflowClient(tracking_uri=store)
    # Two jobs creating the store and the experiment at once can race: the sweep owner does it.
    client.create_experiment("sweep", artifact_location=(tmp_path / "artifacts").as_uri())

    env = {**app_env(tmp_path), "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(
        [
            str(BIN / "motionnet-train"),
            "-m",
            "hydra/launcher=local",
            "experiment=smoke",
            "seed=1,2",
            f"logger.tracking_uri={store}",
            "logger.experiment_name=sweep",
            "baseline_static=false",
            "trainer.limit_train_batches=1",
            "trainer.limit_val_batches=1",
            "trainer.limit_test_batches=1",
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "Joblib.Parallel(n_jobs=2" in proc.stdout + proc.stderr

    runs = client.search_runs([client.get_experiment_by_name("sweep").experiment_id])
    runs = [r for r in runs if "seed" in r.data.params]  # the jobs (a sweep may add a parent)
    assert sorted(r.data.params["seed"] for r in runs) == ["1", "2"]
    assert all(r.info.status == "FINISHED" for r in runs)
    assert all((tmp_path / "artifacts").as_uri() in r.info.artifact_uri for r in runs)
    sweeps = list((tmp_path / "runs" / "train_multirun").iterdir())
    assert len(sweeps) == 1
    jobs = {p.name for p in sweeps[0].iterdir() if p.is_dir() and p.name.isdigit()}
    assert jobs == {"0", "1"}
    for job in ("0", "1"):
        assert (sweeps[0] / job / "checkpoints" / "last.ckpt").is_file()


def test_a_launcher_that_cannot_launch_closes_the_sweeps_parent_run_failed(
    tmp_path, monkeypatch, capsys
):
    """The parent run is opened when the multirun starts; a launcher that then fails (joblib
    with n_jobs=0 here) must not leave it RUNNING: FAILED, with the error as tag."""
    from mlflow.tracking import MlflowClient

    from motionnet_pl import train

    store = f"sqlite:///{tmp_path}/mlflow.db"
    monkeypatch.setenv("MOTIONNET_HOME", str(tmp_path))
    monkeypatch.setattr(
        sys,
        "argv",
        [
            "motionnet-train",
            "-m",
            "debug=smoke",
            "hydra/launcher=local",
            "hydra.launcher.n_jobs=0",
            "seed=1,2",
            f"logger.tracking_uri={store}",
            "logger.experiment_name=broken",
        ],
    )
    with pytest.raises(ValueError, match="n_jobs == 0"):
        train.main()
    client = MlflowClient(tracking_uri=store)
    (parent,) = client.search_runs([client.get_experiment_by_name("broken").experiment_id])
    assert parent.data.tags["sweep"] == "parent"
    assert parent.info.status == "FAILED"
    assert parent.data.tags["error"] == "ValueError: n_jobs == 0 in Parallel has no meaning"


def test_a_launcher_without_its_plugin_is_refused_before_the_parent_run(no_cluster_env):
    from motionnet_pl.apps import check_sweep
    from motionnet_pl.errors import ConfigError

    cfg = compose_train("hydra/launcher=ray_cluster")
    with pytest.raises(ConfigError, match="hydra/launcher=ray_cluster: cannot import"):
        check_sweep(cfg)
    check_sweep(compose_train("hydra/launcher=local"))  # an installed one passes
