"""The MLflow model: logged through ``mlflow.pytorch.log_model`` as a logged model of the run,
optionally registered, carrying the checkpoint (weights and config) it was built from."""

from __future__ import annotations

import pytest
import torch

from motionnet_pl.checkpoints.loader import checkpoint_config, load_network
from motionnet_pl.errors import ConfigError
from motionnet_pl.tracking.model import PackedMotionNet, log_mlflow_model, run_model_checkpoint
from motionnet_pl.tracking.store import TrackingError
from tests.helpers import compose_train, random_bev, random_bn_model

SHAPE = (5, 13, 16, 16)  # T, Z, H, W of one clip: the release network on a 16 x 16 crop


def _logger(tmp_path, name: str = "models"):
    from lightning.pytorch.loggers import MLFlowLogger

    store = f"sqlite:///{tmp_path}/mlflow.db"
    logger = MLFlowLogger(name, tracking_uri=store, artifact_location=str(tmp_path / "art"))
    return store, logger


def test_the_model_is_the_runs_logged_model_registered_with_its_checkpoint(tmp_path):
    from mlflow.pytorch import load_model
    from mlflow.tracking import MlflowClient

    store, logger = _logger(tmp_path)
    net = random_bn_model(0)
    config = checkpoint_config(compose_train())
    uri = log_mlflow_model(logger, net, SHAPE, tmp_path / "out", config, "motionnet-test")
    client = MlflowClient(tracking_uri=store)
    experiment = client.get_run(logger.run_id).info.experiment_id
    (model,) = client.search_logged_models(
        [experiment], filter_string=f"source_run_id = '{logger.run_id}'"
    )
    assert uri == f"models:/{model.model_id}" and model.name == "model"
    (version,) = client.search_model_versions("name = 'motionnet-test'")
    assert version.run_id == logger.run_id and version.source == uri

    bev = random_bev(size=16, density=0.1)
    with torch.no_grad():
        want = net(bev)
        served = PackedMotionNet.unpack(load_model(model.artifact_location)(bev))  # the pt2 graph
    path, what = run_model_checkpoint(store, logger.run_id, tmp_path / "fetched")
    assert what.startswith(f"the logged model {uri} of run {logger.run_id}")
    loaded = load_network(path)  # the carried config rebuilds the network
    assert loaded.config["model"] == config["model"]
    with torch.no_grad():
        again = loaded.net(bev)
    for field in ("disp", "cls", "state"):
        torch.testing.assert_close(getattr(served, field), getattr(want, field))
        torch.testing.assert_close(getattr(again, field), getattr(want, field))


def test_a_run_without_a_model_gives_its_checkpoint_artifact_or_one_line(tmp_path):
    from mlflow.tracking import MlflowClient

    store, logger = _logger(tmp_path)
    client = MlflowClient(tracking_uri=store)
    with pytest.raises(TrackingError, match=r"no logged model with motionnet.ckpt and no chec"):
        run_model_checkpoint(store, logger.run_id, tmp_path / "a")
    for name in ("epoch000.ckpt", "epoch001.ckpt"):
        (tmp_path / name).write_bytes(name.encode())
        client.log_artifact(logger.run_id, str(tmp_path / name), "checkpoints")
    path, what = run_model_checkpoint(store, logger.run_id, tmp_path / "b")
    assert path.read_bytes() == b"epoch001.ckpt"  # the newest name
    assert what == f"the checkpoint checkpoints/epoch001.ckpt of run {logger.run_id}"
    with pytest.raises(TrackingError, match="run_id=nope: no such run in the MLflow store"):
        run_model_checkpoint(store, "nope", tmp_path / "c")
    missing = tmp_path / "other" / "mlflow.db"
    with pytest.raises(TrackingError, match=f"no MLflow store at {missing}"):
        run_model_checkpoint(f"sqlite:///{missing}", logger.run_id, tmp_path / "d")
    assert not missing.parent.exists()  # not created by asking


def test_a_registry_name_is_checked_with_the_config():
    from motionnet_pl.config.schema import validate_config

    validate_config(compose_train("registered_model_name=motionnet-smoke"))
    with pytest.raises(ConfigError, match=r"registered_model_name='a/b': expected a model regi"):
        validate_config(compose_train("registered_model_name=a/b"))
    with pytest.raises(ConfigError, match=r"registered_model_name='x': expected log_mlflow_mo"):
        validate_config(compose_train("registered_model_name=x", "log_mlflow_model=false"))
