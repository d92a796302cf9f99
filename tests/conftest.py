"""Shared test fixtures."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

if os.environ.get("PYTEST_XDIST_WORKER"):
    # Two workers on two cores: one thread each (and in the apps they start), not two each.
    os.environ["OMP_NUM_THREADS"] = "1"
    import torch

    torch.set_num_threads(1)

from tests.fixtures.mini_nuscenes import MiniNuScenes, write_mini_nuscenes
from tests.helpers import run_app


@pytest.fixture
def mini_nuscenes(tmp_path) -> MiniNuScenes:
    """The hand-built nuScenes-format dataset of ``tests/fixtures/mini_nuscenes.py``."""
    return write_mini_nuscenes(tmp_path / "mini")


@pytest.fixture(autouse=True)
def _tracking_uri_env_kept():
    """Lightning's MLFlowLogger sets MLFLOW_TRACKING_URI for the whole process when a test
    builds one in-process: no test may leak it into the apps later tests start."""
    from motionnet_pl.tracking.store import tracking_env_kept

    with tracking_env_kept():
        yield


@pytest.fixture(scope="session")
def home(tmp_path_factory) -> Path:
    """The one trained smoke model of the suite: a project home whose smoke world, cache and
    one finished ``experiment=smoke`` run (MLflow store, checkpoints, stdout) exist."""
    home = tmp_path_factory.mktemp("home")
    proc = run_app("motionnet-train", home, "experiment=smoke")
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    (home / "train_stdout.txt").write_text(proc.stdout)
    return home


@pytest.fixture(scope="session")
def smoke_data(home) -> Path:
    """The data folder of ``home``: the smoke world and its cache (read, never rewritten)."""
    return home / "data_cache"


@pytest.fixture(scope="session")
def sweep(tmp_path_factory, smoke_data):
    """(home, client, parent run, [child runs]) of one two-job smoke multirun (on the smoke
    world and cache of ``home``: only the two trainings run)."""
    from mlflow.tracking import MlflowClient

    home = tmp_path_factory.mktemp("sweep_home")
    (home / "data_cache").symlink_to(smoke_data)  # not an override: rows are named by theirs
    proc = run_app("motionnet-train", home, "-m", "experiment=smoke", "seed=1,2")
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    client = MlflowClient(tracking_uri=f"sqlite:///{home}/runs/mlflow.db")
    exp = client.get_experiment_by_name("motionnet-smoke")
    runs = client.search_runs([exp.experiment_id], order_by=["attributes.start_time ASC"])
    parents = [r for r in runs if r.data.tags.get("sweep") == "parent"]
    assert len(parents) == 1, [r.data.tags for r in runs]
    children = [r for r in runs if r.data.tags.get("mlflow.parentRunId")]
    return home, client, parents[0], children


# Under pytest-xdist (`make test` runs two workers), every test of the trained smoke home runs
# in one worker, so the home and the sweep are built once per run.
SMOKE_HOME_FIXTURES = {"home", "smoke_data", "sweep"}


def pytest_collection_modifyitems(config, items):
    for item in items:
        if SMOKE_HOME_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.xdist_group("smoke_home"))
