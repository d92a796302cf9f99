"""The Hydra apps end to end: train -> MLflow run -> eval, experiment files, bad input.

One tiny synthetic world and its cache (experiment=smoke) are built once per session and
shared; every app run points ``paths.root_dir`` at that session folder.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.core.hydra_config import HydraConfig

from motionnet_pl import eval as eval_app
from motionnet_pl import train as train_app
from motionnet_pl.config.compose import CONF_DIR
from motionnet_pl.train import train
from tests.helpers import mlflow_runs, run_app, run_main, smoke_world_overrides

EXPERIMENTS = sorted(p.stem for p in (Path(CONF_DIR) / "experiment").glob("*.yaml"))


def test_train_app_records_an_mlflow_run_and_prints_the_table(home):
    stdout = (home / "train_stdout.txt").read_text()
    assert "Static Model" in stdout and "MotionNet" in stdout and "MCA" in stdout
    client, runs = mlflow_runs(home, "motionnet-smoke")
    run = runs[0]
    assert run.info.status == "FINISHED"
    params = run.data.params
    assert params["model._target_"] == "motionnet_pl.models.motionnet.MotionNet"
    assert params["data.num_frames"] == "5"
    assert params["optim.optimizer.lr"] == "0.002"  # optim=adam: single clips (SPEC section 4)
    metrics = run.data.metrics
    for key in ("train/loss", "train/loss_cls", "val/loss", "test/err_static_mean", "test/oa"):
        assert key in metrics, f"{key} not logged; have {sorted(metrics)}"
    history = client.get_metric_history(run.info.run_id, "train/loss")
    assert len(history) >= 2  # logged per step
    artifacts = {a.path for a in client.list_artifacts(run.info.run_id)}
    assert {"config_resolved.yaml", "eval_table.md", "eval_table.json"} <= artifacts
    assert any(
        a.path.endswith(".ckpt") for a in client.list_artifacts(run.info.run_id, "checkpoints")
    )


def test_eval_app_reads_an_official_checkpoint(home, tmp_path, monkeypatch, capsys):
    from motionnet_pl.checkpoints.official import (
        build_official_architecture,
        save_official_checkpoint,
    )

    path = tmp_path / "official.pth"
    save_official_checkpoint(build_official_architecture(), path)
    argv = ["motionnet-eval", "experiment=smoke", f"ckpt_path={path}", "baseline_static=false"]
    code, out, err = run_main(monkeypatch, capsys, eval_app.main, argv, home=home)
    assert code == 0, err[-3000:]
    assert "MotionNet" in out


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda p: None, "checkpoint not found"),
        (lambda p: torch.save({"weights": torch.zeros(2)}, p), "foreign checkpoint"),
        (
            lambda p: torch.save({"state_dict": {"net.other.weight": torch.zeros(2)}}, p),
            "another architecture",
        ),
    ],
    ids=["missing", "foreign", "other-architecture"],
)
def test_eval_app_refuses_bad_checkpoints_with_one_clear_line(
    monkeypatch, capsys, tmp_path, make, message
):
    path = tmp_path / "bad.ckpt"
    make(path)
    argv = ["motionnet-eval", "experiment=smoke", f"ckpt_path={path}"]
    code, _, err = run_main(monkeypatch, capsys, eval_app.main, argv, home=tmp_path / "home")
    assert code == 2
    assert message in err
    assert "Traceback" not in err


def test_a_data_root_without_dataset_or_cache_is_refused(monkeypatch, capsys, tmp_path):
    argv = [
        "motionnet-train",
        "data=nuscenes",
        "trainer=cpu",
        f"data.root={tmp_path / 'nowhere'}",
        f"data.cache_dir={tmp_path / 'nocache'}",
        "~logger",  # refused at the data, before a store would matter
    ]
    code, _, err = run_main(monkeypatch, capsys, train_app.main, argv, home=tmp_path / "home")
    assert code == 2
    assert "nowhere" in err
    assert "Traceback" not in err


@pytest.mark.parametrize(
    "experiment",
    # The paper tables' rows compose in tests/config/test_tables.py; one batch of each is slow.
    [
        e if e in ("default", "smoke") else pytest.param(e, marks=pytest.mark.slow)
        for e in EXPERIMENTS
    ],
)
def test_every_experiment_composes_and_runs_one_batch(home, experiment, tmp_path):
    """Each experiment file, on the shared smoke data, runs one train/val/test batch."""
    overrides = [
        f"experiment={experiment}",
        *smoke_world_overrides(home),
        "trainer.fast_dev_run=1",
        "trainer.enable_progress_bar=false",
        "~logger",
        f"paths.root_dir={home}",
        f"paths.output_dir={tmp_path}",
        "callbacks.model_checkpoint.dirpath=null",
    ]
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose("train", overrides=overrides, return_hydra_config=True)
        HydraConfig.instance().set_config(cfg)
        results = train(cfg)
    assert "table" in results


@pytest.mark.parametrize(
    ("overrides", "best", "want"),
    [
        ([], "runs/x/epoch003.ckpt", "runs/x/epoch003.ckpt"),  # new work: best on val/loss
        (["test_checkpoint=last"], "runs/x/epoch003.ckpt", None),  # the last epoch's weights
        (["experiment=paper_table1"], "runs/x/epoch003.ckpt", None),  # paper rows: last
        (["train=false"], "runs/x/epoch003.ckpt", None),  # nothing trained: the given weights
        ([], "", None),  # no best checkpoint written
    ],
)
def test_the_tested_checkpoint_follows_test_checkpoint(overrides, best, want):
    from motionnet_pl.builders import tested_checkpoint
    from motionnet_pl.config.compose import compose_config

    assert tested_checkpoint(compose_config("train", *overrides), best) == want


def test_an_unknown_test_checkpoint_is_refused_by_name():
    from motionnet_pl.config.compose import compose_config
    from motionnet_pl.config.schema import validate_config
    from motionnet_pl.errors import ConfigError

    with pytest.raises(ConfigError, match="test_checkpoint.*one of last, best"):
        validate_config(compose_config("train", "test_checkpoint=first"))


def test_train_false_tests_the_given_weights_in_a_new_run(home, monkeypatch, capsys):
    """``train=false ckpt_path=X``: X's weights are tested (the metrics equal the training
    run's own test of X), as a new MLflow run tagged with X's run, which stays as it was."""
    client, runs = mlflow_runs(home, "motionnet-smoke")
    (trained,) = [r for r in runs if "train/loss" in r.data.metrics]
    job = next((home / "runs" / "train").glob("*/checkpoints/last.ckpt")).parent
    (best,) = job.glob("epoch*.ckpt")  # smoke: one epoch, the checkpoint its test used
    before = client.get_run(trained.info.run_id).data
    argv = ["motionnet-train", "experiment=smoke", "train=false", f"ckpt_path={best}"]
    code, _, err = run_main(monkeypatch, capsys, train_app.main, argv, home=home)
    assert code == 0, err[-3000:]
    _, after = mlflow_runs(home, "motionnet-smoke")
    (new,) = [r for r in after if r.data.tags.get("source_run_id") == trained.info.run_id]
    assert new.info.run_id != trained.info.run_id and new.info.status == "FINISHED"
    keys = [k for k in before.metrics if k.startswith("test/") and "seconds" not in k]
    assert len(keys) > 10
    for key in keys:
        assert new.data.metrics[key] == pytest.approx(before.metrics[key], rel=1e-5), key
    again = client.get_run(trained.info.run_id).data
    assert again.metrics == before.metrics and again.tags == before.tags
    # The checkpoint carries the run's config as plain data.
    from motionnet_pl.checkpoints.loader import CONFIG_KEY

    carried = torch.load(best, map_location="cpu", weights_only=True)[CONFIG_KEY]
    assert carried["data"]["grid"]["x_range"] == [-8.0, 8.0]
    assert carried["model"]["_target_"] == "motionnet_pl.models.motionnet.MotionNet"


def test_eval_of_a_checkpoint_alone_rebuilds_its_run(home, monkeypatch, capsys):
    """``motionnet-eval ckpt_path=X`` without ``experiment=smoke``: the smoke grid, world and
    model come from X; another grid on the command line is refused by name."""
    job = next((home / "runs" / "train").glob("*/checkpoints/last.ckpt")).parent
    (best,) = job.glob("epoch*.ckpt")
    proc = run_app("motionnet-eval", home, f"ckpt_path={best}", "logger.experiment_name=alone")
    assert proc.returncode == 0, proc.stderr[-3000:]
    client, (run,) = mlflow_runs(home, "alone")
    assert run.data.params["data.grid.x_range"] == "[-8.0, 8.0]"
    _, runs = mlflow_runs(home, "motionnet-smoke")
    (trained,) = [r for r in runs if "train/loss" in r.data.metrics]
    for key in ("test/err_static_mean", "test/oa", "test/mca"):
        assert run.data.metrics[key] == pytest.approx(trained.data.metrics[key], rel=1e-5), key
    argv = ["motionnet-eval", f"ckpt_path={best}", "data.grid.x_range=[-16,16]"]
    code, _, err = run_main(monkeypatch, capsys, eval_app.main, argv, home=home)
    assert code == 2 and "trained with data.grid=" in err
    assert err.strip().count("\n") == 0, err


def test_a_jobs_user_error_exits_2_in_a_run_and_is_raised_on_in_a_multirun(capsys):
    """In a multirun the job's error is printed there and raised on (Hydra records the job as
    failed, the others go on); in a run it is the one line and exit 2."""
    from motionnet_pl.apps import job_errors
    from motionnet_pl.errors import ConfigError, in_multirun
    from tests.helpers import compose_train

    def task(cfg):
        raise ConfigError(f"config x={cfg.get('x')}: expected y")

    job = job_errors(task)
    assert (job.__name__, job.__module__) == ("task", __name__)  # Hydra names jobs by these
    compose_train()
    assert not in_multirun()
    with pytest.raises(SystemExit) as exc:
        job({"x": 1})
    assert exc.value.code == 2
    compose_train("hydra.mode=MULTIRUN")
    assert in_multirun()
    with pytest.raises(ConfigError, match="expected y"):
        job({"x": 1})
    assert capsys.readouterr().err == "error: config x=1: expected y\n" * 2
    HydraConfig.instance().cfg = None  # leave no Hydra context to other tests
    assert not in_multirun()


def test_a_user_error_inside_the_job_is_one_line_and_exit_2(monkeypatch, capsys, tmp_path):
    """The config passes the check before the start; the job itself then finds no checkpoint."""
    import sys

    from motionnet_pl import eval as eval_app

    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    monkeypatch.setenv("MOTIONNET_HOME", str(tmp_path))
    argv = ["motionnet-eval", "debug=smoke", f"ckpt_path={tmp_path}/nope.ckpt"]
    monkeypatch.setattr(sys, "argv", argv)
    with pytest.raises(SystemExit) as exc:
        eval_app.main()
    err = capsys.readouterr().err
    assert exc.value.code == 2
    assert err.startswith("error: ") and "nope.ckpt" in err and "not found" in err
    assert err.count("\n") == 1 and "Traceback" not in err
    HydraConfig.instance().cfg = None
