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


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> str:
    """One SQLite store for the module (creating one is the slow part); each test its own
    experiment in it."""
    return f"sqlite:///{tmp_path_factory.mktemp('store')}/mlflow.db"


def _logger(store: str, tmp_path):
    from lightning.pytorch.loggers import MLFlowLogger

    name = f"models-{tmp_path.name}"
    logger = MLFlowLogger(name, tracking_uri=store, artifact_location=str(tmp_path / "art"))
    return store, logger


def test_the_model_is_the_runs_logged_model_registered_with_its_checkpoint(store, tmp_path):
    from mlflow.pytorch import load_model
    from mlflow.tracking import MlflowClient

    store, logger = _logger(store, tmp_path)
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


def test_a_run_without_a_model_gives_its_checkpoint_artifact_or_one_line(store, tmp_path):
    from mlflow.tracking import MlflowClient

    store, logger = _logger(store, tmp_path)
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


@pytest.mark.slow  # starts an MLflow model server
def test_mlflow_models_serve_answers_with_the_eager_outputs(store, tmp_path):
    """``mlflow models serve`` (loopback, a free port, this environment) of a logged model
    answers ``/invocations`` with the packed outputs of the eager network."""
    import json
    import os
    import signal
    import subprocess
    import sys
    import time
    import urllib.error
    import urllib.request
    from pathlib import Path

    import numpy as np

    from tests.helpers import free_port

    store, logger = _logger(store, tmp_path)
    net = random_bn_model(0)
    uri = log_mlflow_model(logger, net, SHAPE, tmp_path / "out", checkpoint_config(compose_train()))
    port = free_port()
    bin_dir = Path(sys.executable).parent  # mlflow starts uvicorn of this environment
    env = {**os.environ, "MLFLOW_TRACKING_URI": store}
    env["PATH"] = f"{bin_dir}{os.pathsep}{env.get('PATH', '')}"
    command = [str(bin_dir / "mlflow"), "models", "serve", "-m", uri]
    command += ["--env-manager", "local", "-h", "127.0.0.1", "-p", str(port)]
    log = (tmp_path / "serve.log").open("w")
    server = subprocess.Popen(
        command, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True
    )
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 180
        while True:
            assert server.poll() is None, (tmp_path / "serve.log").read_text()[-3000:]
            try:
                with urllib.request.urlopen(f"{base}/ping", timeout=2):
                    break
            except (urllib.error.URLError, OSError):
                assert time.monotonic() < deadline, "the model server did not start"
                time.sleep(1.0)
        bev = random_bev(size=16, density=0.1)
        request = urllib.request.Request(
            f"{base}/invocations",
            data=json.dumps({"inputs": bev.numpy().tolist()}).encode(),
            headers={"Content-Type": "application/json"},
        )
        with urllib.request.urlopen(request, timeout=60) as response:
            answer = np.asarray(json.loads(response.read())["predictions"], dtype=np.float32)
    finally:
        os.killpg(server.pid, signal.SIGTERM)  # the server and its workers, ours alone
        server.wait(timeout=30)
        log.close()
    with torch.no_grad():
        want = PackedMotionNet(net).eval()(bev).numpy()
    assert answer.shape == want.shape == (1, 2 * 20 + 7, 16, 16)
    np.testing.assert_allclose(answer, want, rtol=1e-5, atol=1e-5)
