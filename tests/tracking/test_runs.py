"""MLflow structure: a multirun is one parent with child runs; the report on it; the logged
model loads back; a tracking server on loopback; an unreachable store fails before training.

One two-job multirun (``experiment=smoke seed=1,2``) is run once for this module.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest
import torch

from motionnet_pl.tracking.model import PackedMotionNet
from motionnet_pl.tracking.runs import DEFAULT_TABLE, git_commit, job_tags, row_name
from motionnet_pl.tracking.store import TrackingError, check_tracking_uri
from tests.helpers import BIN, compose_train, free_port, run_app, run_main


def test_a_multirun_is_one_parent_with_two_tagged_children(sweep):
    home, client, parent, children = sweep
    assert parent.info.status == "FINISHED"
    assert parent.data.tags["table"] == "none"  # as its children: a sweep outside the tables
    assert len(children) == 2
    assert {c.data.tags["mlflow.parentRunId"] for c in children} == {parent.info.run_id}
    from motionnet_pl.data.cache_index import load_cache

    caches = list((home / "data_cache").glob("*/*_cache/*/manifest.json"))
    assert len(caches) == 1
    expected_fp = load_cache(caches[0].parent)["fingerprint"]
    for child, seed in zip(children, ("1", "2"), strict=True):
        tags = child.data.tags
        assert tags["experiment"] == "smoke"
        assert tags["table"] == "none"  # a sweep outside the paper tables
        assert tags["row"] == f"seed={seed}"
        assert tags["overrides"] == f"experiment=smoke seed={seed}"
        assert tags["git_commit"] == git_commit()
        assert tags["data_fingerprint"] == expected_fp
        assert child.data.params["seed"] == seed
        assert child.info.status == "FINISHED"
        for key in ("train/loss", "val/loss", "test/err_static_mean", "test/oa"):
            assert key in child.data.metrics, key
        artifacts = {a.path for a in client.list_artifacts(child.info.run_id)}
        assert {"config_resolved.yaml", "overrides.yaml", "eval_table.md"} <= artifacts
        models = client.search_logged_models(
            [child.info.experiment_id], filter_string=f"source_run_id = '{child.info.run_id}'"
        )
        assert [m.name for m in models] == ["model"]  # the run's logged model (MLflow 3)
        figures = client.list_artifacts(child.info.run_id, "figures/test")
        assert figures and all(f.path.endswith(".png") and f.file_size > 0 for f in figures)


def test_the_report_on_the_sweep_has_its_two_rows_with_the_logged_numbers(sweep, tmp_path):
    from motionnet_pl.tracking.report import main

    home, client, parent, children = sweep
    # The sweep callback already wrote and logged the report to the parent run.
    logged = {a.path for a in client.list_artifacts(parent.info.run_id, "report")}
    assert {"report/report.md", "report/report.csv", "report/report.png"} <= logged
    uri = f"sqlite:///{home}/runs/mlflow.db"
    assert (
        main(["--tracking-uri", uri, "--parent", parent.info.run_id, "--out", str(tmp_path)]) == 0
    )
    lines = (tmp_path / "report.md").read_text().splitlines()
    table = lines[: lines.index("")] if "" in lines else lines  # the horizon table follows
    rows = {line.split("|")[1].strip(): line for line in table[2:]}
    assert list(rows) == ["seed=1", "seed=2", "MotionNet (paper)"]
    for child, seed in zip(children, ("1", "2"), strict=True):
        cells = [c.strip() for c in rows[f"seed={seed}"].split("|")[2:-1]]
        assert cells[0] == f"{child.data.metrics['test/err_static_mean']:.4f}"
        assert cells[12] == f"{100 * child.data.metrics['test/oa']:.1f}"


def test_the_logged_model_loads_back_and_gives_the_networks_outputs(sweep):
    import mlflow
    import mlflow.pytorch

    from motionnet_pl.models.backbones.stpn import STPN
    from motionnet_pl.models.heads import MotionNetHeads
    from motionnet_pl.models.motionnet import MotionNet

    home, client, _, children = sweep
    run_id = children[0].info.run_id
    ckpt = next(Path(a.path) for a in client.list_artifacts(run_id, "checkpoints"))
    local = client.download_artifacts(run_id, str(ckpt))
    state = torch.load(local, map_location="cpu", weights_only=True)["state_dict"]
    net = MotionNet(STPN(in_channels=13, num_frames=5), MotionNetHeads(in_channels=32)).eval()
    net.load_state_dict({k.removeprefix("net."): v for k, v in state.items()})
    bev = (torch.rand(1, 5, 13, 64, 64, generator=torch.Generator().manual_seed(0)) < 0.05).float()
    # mlflow.set_tracking_uri also sets MLFLOW_TRACKING_URI, which the logger config reads:
    # restore the environment as it was, so later apps started by the tests keep their store.
    previous, env = mlflow.get_tracking_uri(), os.environ.get("MLFLOW_TRACKING_URI")
    mlflow.set_tracking_uri(f"sqlite:///{home}/runs/mlflow.db")
    try:
        loaded = mlflow.pytorch.load_model(f"runs:/{run_id}/model")
    finally:
        mlflow.set_tracking_uri(previous)
        if env is None:
            os.environ.pop("MLFLOW_TRACKING_URI", None)
        else:
            os.environ["MLFLOW_TRACKING_URI"] = env
    with torch.no_grad():
        expected = net(bev)
        got = PackedMotionNet.unpack(loaded(bev))
    for field in ("disp", "cls", "state"):
        torch.testing.assert_close(getattr(got, field), getattr(expected, field))
    assert got.disp.shape == (1, 20, 2, 64, 64)


def test_row_names_come_from_the_overrides_without_the_experiment():
    assert row_name(["experiment=smoke", "seed=1", "optim.optimizer.lr=0.001"], "M") == (
        "seed=1 optim.optimizer.lr=0.001"
    )
    assert row_name(["experiment=smoke"], "MotionNet") == "MotionNet"


def test_a_paper_row_is_tagged_with_its_table_and_label_and_other_runs_by_their_overrides():
    tags = job_tags(compose_train("experiment=paper_table3", "row=table3/icp"))
    assert (tags["experiment"], tags["table"], tags["row"], tags["method_name"]) == (
        "paper_table3",
        "3",
        "ICP",
        "ICP",
    )
    assert tags["overrides"] == "experiment=paper_table3 row=table3/icp"
    plain = job_tags(compose_train("experiment=smoke", "seed=1"))
    assert (plain["table"], plain["row"], plain["method_name"]) == (
        DEFAULT_TABLE,
        "seed=1",
        "MotionNet",
    )


def test_an_unreachable_tracking_server_is_named_before_training(monkeypatch, capsys, tmp_path):
    from motionnet_pl import train

    port = free_port()
    uri = f"http://127.0.0.1:{port}"
    with pytest.raises(TrackingError, match=f"127.0.0.1:{port}.*cannot be reached"):
        check_tracking_uri(uri, timeout=2.0)
    start = time.monotonic()
    argv = ["motionnet-train", "experiment=smoke", f"logger.tracking_uri={uri}"]
    code, out, err = run_main(monkeypatch, capsys, train.main, argv, home=tmp_path)
    assert code == 2
    assert f"127.0.0.1:{port}" in err and "Traceback" not in err
    assert "Epoch" not in out + err  # no training started
    assert not (tmp_path / "data_cache").exists()
    assert time.monotonic() - start < 60


@pytest.mark.slow  # an MLflow server process and a training run
def test_training_against_an_mlflow_server_on_loopback(sweep, tmp_path):
    """`mlflow server` with a SQLite backend on 127.0.0.1, the smoke run logged to it."""
    from mlflow.tracking import MlflowClient

    home = sweep[0]
    port = free_port()
    uri = f"http://127.0.0.1:{port}"
    server = subprocess.Popen(
        [
            str(BIN / "mlflow"), "server",
            "--backend-store-uri", f"sqlite:///{tmp_path}/db.sqlite",
            "--artifacts-destination", str(tmp_path / "artifacts"),
            "--host", "127.0.0.1", "--port", str(port), "--workers", "1",
        ],
        cwd=tmp_path,
        start_new_session=True,  # its own process group: the workers it forks end with it
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                with urllib.request.urlopen(f"{uri}/health", timeout=1):
                    break
            except OSError:
                if server.poll() is not None or time.monotonic() > deadline:
                    pytest.fail(f"mlflow server did not start: {server.stderr.read()[-2000:]}")
                time.sleep(0.5)
        proc = run_app(
            "motionnet-train",
            home,
            "experiment=smoke",
            f"logger.tracking_uri={uri}",
            "logger.artifact_location=null",  # the server's proxied artifact store
            "logger.experiment_name=served",
            "log_mlflow_model=false",
            "callbacks.bev_figures.num_val=0",
        )
        assert proc.returncode == 0, proc.stderr[-3000:]
        client = MlflowClient(tracking_uri=uri)
        exp = client.get_experiment_by_name("served")
        (run,) = client.search_runs([exp.experiment_id])
        assert run.info.status == "FINISHED"
        assert "test/err_static_mean" in run.data.metrics
        assert "eval_table.md" in {a.path for a in client.list_artifacts(run.info.run_id)}
    finally:
        os.killpg(server.pid, signal.SIGTERM)
        try:
            server.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(server.pid, signal.SIGKILL)
            server.wait()


def test_git_commit_outside_a_checkout_is_unknown(tmp_path):
    assert git_commit(tmp_path) == "unknown"
    assert len(git_commit()) in (40, len("unknown"))


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-q"]))


def test_a_run_leaves_the_process_tracking_uri_as_it_was(monkeypatch):
    """Lightning's MLFlowLogger sets MLFLOW_TRACKING_URI for the whole process; a later run in
    the same process (and every app it starts) must not inherit the first run's store."""
    import mlflow

    from motionnet_pl.tracking.store import TRACKING_URI_ENV, tracking_env_kept

    monkeypatch.delenv(TRACKING_URI_ENV, raising=False)
    previous = mlflow.get_tracking_uri()
    try:
        with tracking_env_kept():
            mlflow.set_tracking_uri("sqlite:////tmp/elsewhere.db")
            assert os.environ.get(TRACKING_URI_ENV) == "sqlite:////tmp/elsewhere.db"
        assert TRACKING_URI_ENV not in os.environ
        monkeypatch.setenv(TRACKING_URI_ENV, "http://127.0.0.1:5000")
        with tracking_env_kept():
            os.environ[TRACKING_URI_ENV] = "sqlite:////tmp/other.db"
        assert os.environ[TRACKING_URI_ENV] == "http://127.0.0.1:5000"
    finally:
        mlflow.set_tracking_uri(previous)
