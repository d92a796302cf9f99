"""A resume continues its own run with its own config; ``init_from`` starts a new run from a
checkpoint's weights. Both are decided from the file before any MLflow run is touched."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from motionnet_pl import train as train_app
from motionnet_pl.checkpoints.loader import CONFIG_KEY, CheckpointError
from motionnet_pl.errors import ConfigError
from motionnet_pl.training.checkpointing import RUN_ID_FILE, resolve_resume
from motionnet_pl.training.resume import TRAINING_KEY, resolve_init, run_config
from tests.helpers import compose_train, fast_overrides, mlflow_runs, run_main

SMOKE = ("experiment=smoke", "logger=csv")


def _checkpoint(tmp_path: Path, *overrides: str, config: bool = True) -> Path:
    """A checkpoint written by a run of ``overrides``: its net's weights and its run config."""
    from motionnet_pl.builders import build_module

    cfg = compose_train(*SMOKE, *overrides)
    module = build_module(cfg)
    obj = {"state_dict": module.state_dict()}
    if config:
        obj[CONFIG_KEY] = run_config(cfg)
    path = tmp_path / "checkpoints" / "last.ckpt"
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(obj, path)
    (path.parent / RUN_ID_FILE).write_text("run-a\n")
    return path


def _cfg(*overrides: str):
    return compose_train(*SMOKE, *overrides)


def test_a_resume_with_the_runs_config_continues_its_run(tmp_path):
    path = _checkpoint(tmp_path)
    carried = torch.load(path, weights_only=True)[CONFIG_KEY]
    assert carried[TRAINING_KEY]["optim"]["optimizer"]["lr"] == 0.002
    assert carried[TRAINING_KEY]["seed"] == 42
    # How long to train and where to log may change on a resume.
    got = resolve_resume(_cfg(f"ckpt_path={path}", "trainer.max_epochs=3", "metrics.border=1"))
    assert got == (str(path), "run-a")


@pytest.mark.parametrize(
    ("override", "named"),
    [
        ("optim.optimizer.lr=0.01", "optim.optimizer.lr=0.002 (asked: optim.optimizer.lr=0.01)"),
        ("loss.terms.cls.weight=2.0", "loss.terms.cls.weight=1.0 (asked: loss.terms.cls."),
        ("optim=mgda", "optim."),
        ("seed=3", "seed=42 (asked: seed=3)"),
        ("data.batch_size=2", "data.batch_size=1 (asked: data.batch_size=2)"),
        ("data.grid.x_range=[-16.0,16.0]", "data.grid.x_range=[-8.0, 8.0]"),
        ("model/backbone=stpn_tsm", "model.backbone"),
    ],
)
def test_a_resume_with_another_config_is_refused_naming_the_difference(tmp_path, override, named):
    path = _checkpoint(tmp_path)
    with pytest.raises(CheckpointError) as info:
        resolve_resume(_cfg(f"ckpt_path={path}", override))
    message = str(info.value)
    assert named in message and "init_from=" in message and "\n" not in message, message


def test_testing_a_checkpoint_with_another_config_is_not_a_resume(tmp_path):
    path = _checkpoint(tmp_path)
    got = resolve_resume(_cfg("train=false", f"ckpt_path={path}", "optim.optimizer.lr=0.01"))
    assert got == (str(path), "run-a")


def test_a_checkpoint_without_a_config_cannot_be_resumed_but_can_start_a_new_run(tmp_path):
    path = _checkpoint(tmp_path, config=False)
    with pytest.raises(CheckpointError, match="carries no run config.*init_from="):
        resolve_resume(_cfg(f"ckpt_path={path}"))
    assert resolve_init(_cfg(f"init_from={path}")) == (str(path), "run-a")


def test_init_from_refuses_another_architecture_and_conflicting_keys(tmp_path):
    path = _checkpoint(tmp_path)
    assert resolve_init(_cfg(f"init_from={path.parent.parent}")) == (str(path), "run-a")
    assert resolve_init(_cfg(f"init_from={path}", "optim.optimizer.lr=0.01"))[0] == str(path)
    with pytest.raises(CheckpointError, match=r"another architecture: model\.backbone\."):
        resolve_init(_cfg(f"init_from={path}", "model/backbone=stpn_tsm"))
    bare = _checkpoint(tmp_path / "bare", config=False)
    with pytest.raises(CheckpointError, match="do not fit the asked model: .*shape"):
        resolve_init(_cfg(f"init_from={bare}", "data.num_frames=3"))
    with pytest.raises(ConfigError, match="give one"):
        resolve_init(_cfg(f"init_from={path}", f"ckpt_path={path}"))
    # A job script relaunched as it is: ckpt_path=last resumes the job's own checkpoint when
    # it has one (train.py), else the job starts from init_from's weights.
    assert resolve_init(_cfg(f"init_from={path}", "ckpt_path=last"))[0] == str(path)
    with pytest.raises(ConfigError, match="train=false"):
        resolve_init(_cfg(f"init_from={path}", "train=false"))
    with pytest.raises(FileNotFoundError, match="init_from="):
        resolve_init(_cfg(f"init_from={tmp_path}/nope.ckpt"))


def _trained(home: Path):
    client, runs = mlflow_runs(home, "motionnet-smoke")
    trained = [r for r in runs if "train/loss" in r.data.metrics]
    (run,) = [r for r in trained if "source_run_id" not in r.data.tags]
    last = next((home / "runs" / "train").glob("*/checkpoints/last.ckpt"))
    return client, run, last


@pytest.mark.xdist_group("smoke_home")
def test_a_refused_resume_touches_no_run_and_init_from_starts_a_new_one(
    home, monkeypatch, capsys, tmp_path
):
    client, trained, last = _trained(home)
    before = client.get_run(trained.info.run_id)
    _, runs_before = mlflow_runs(home, "motionnet-smoke")
    for override in ("optim.optimizer.lr=0.01", "model/backbone=stpn_tsm"):
        argv = ["motionnet-train", "experiment=smoke", f"ckpt_path={last}", override]
        code, _, err = run_main(monkeypatch, capsys, train_app.main, argv, home=home)
        assert code == 2 and err.startswith("error: ") and err.strip().count("\n") == 0, err
    _, runs_after = mlflow_runs(home, "motionnet-smoke")
    assert len(runs_after) == len(runs_before)  # no run opened
    again = client.get_run(trained.info.run_id)
    assert again.info.status == before.info.status == "FINISHED"
    assert again.data.tags == before.data.tags

    # init_from: a new run from those weights, with its own (fresh) optimizer and epochs.
    argv = [
        "motionnet-train",
        *fast_overrides(home / "data_cache"),
        "logger.experiment_name=init-from",
        f"init_from={last}",
        "optim.optimizer.lr=0.01",
        "trainer.max_epochs=1",
        "trainer.limit_train_batches=1",
        f"paths.output_dir={tmp_path}/out",
    ]
    code, _, err = run_main(monkeypatch, capsys, train_app.main, argv, home=home)
    assert code == 0, err[-3000:]
    _, (new,) = mlflow_runs(home, "init-from")
    assert new.data.tags["source_run_id"] == trained.info.run_id
    assert new.data.tags["source_checkpoint"] == str(last)
    assert new.info.status == "FINISHED" and new.data.params["optim.optimizer.lr"] == "0.01"
    out = torch.load(tmp_path / "out" / "checkpoints" / "last.ckpt", weights_only=True)
    source = torch.load(last, weights_only=True)
    assert source["global_step"] == 2 and out["global_step"] == 1  # fresh loops, one step
    assert client.get_run(trained.info.run_id).data.tags == before.data.tags
