"""debug/, hparams_search/, logger/ and trainer/ groups; tags; the config tree; validation
before anything is opened (composed in-process: fast)."""

from __future__ import annotations

import pytest
from omegaconf import OmegaConf

from motionnet_pl.builders import build_loggers, validate_job_config
from motionnet_pl.config.compose import compose_config
from motionnet_pl.config.tree import config_tree, missing_values
from motionnet_pl.errors import ConfigError
from motionnet_pl.tracking.loggers import logger_nodes, mlflow_logger_node
from motionnet_pl.tracking.runs import config_tags
from motionnet_pl.tracking.store import resolve_tracking_uri
from motionnet_pl.train import optimized_value
from tests.helpers import compose_train

DEBUG = ("default", "fdr", "limit", "overfit", "profiler", "smoke")


@pytest.mark.parametrize("name", DEBUG)
def test_every_debug_config_composes_with_a_paper_table_and_passes_validation(name):
    cfg = compose_train("experiment=paper_table1", f"debug={name}")
    validate_job_config(cfg)
    assert cfg.trainer.accelerator == "cpu" and cfg.trainer.devices == 1
    assert cfg.table == "1"  # the experiment's own keys stay


def test_debug_configs_set_what_their_names_say():
    fdr = compose_train("debug=fdr")
    assert fdr.trainer.fast_dev_run is True and fdr.logger is None and fdr.task_name == "debug"
    assert compose_train("debug=overfit").trainer.overfit_batches == 1
    limit = compose_train("debug=limit").trainer
    assert (limit.max_epochs, limit.limit_train_batches, limit.limit_val_batches) == (2, 3, 2)
    prof = compose_train("debug=profiler").trainer.profiler
    assert prof._target_.endswith("SimpleProfiler")
    # debug=smoke is the smoke world on top of the experiment, after it (it wins).
    smoke = compose_train("experiment=paper_table1", "debug=smoke")
    assert list(smoke.data.grid.x_range) == [-8.0, 8.0] and smoke.data.synthetic.num_scenes == 3
    assert smoke.trainer.limit_train_batches == 2
    assert smoke.logger.experiment_name == "motionnet-paper-table1"
    # Same smoke world (data and grid) as experiment=smoke: one cache serves both.
    ref = compose_train("experiment=smoke")
    assert smoke.data.root == ref.data.root and smoke.data.cache_dir == ref.data.cache_dir


@pytest.mark.parametrize(
    ("trainer", "accelerator", "extra"),
    [
        ("gpu", "gpu", {"devices": 1}),
        ("mps", "mps", {"devices": 1}),
        ("cpu", "cpu", {}),
        ("ddp", "gpu", {"devices": 8}),
        ("ddp_cpu", "cpu", {"devices": 2}),
        ("bf16", "auto", {"precision": "bf16-mixed"}),
    ],
)
def test_trainer_presets(trainer, accelerator, extra):
    cfg = compose_train(f"trainer={trainer}").trainer
    assert cfg.accelerator == accelerator
    assert {k: cfg[k] for k in extra} == extra


@pytest.mark.parametrize(
    ("overrides", "precision", "channels_last", "compile"),
    [
        ([], "32-true", False, False),
        (["speed=bf16"], "bf16-mixed", False, False),
        (["speed=fast"], "auto", True, True),  # the train app resolves it (training.precision)
        (["trainer=bf16"], "bf16-mixed", False, False),  # the old route: speed=bf16
        (["trainer=gpu", "speed=fast"], "auto", True, True),
        (["speed.precision=16-mixed"], "16-mixed", False, False),
    ],
)
def test_the_speed_group_sets_the_trainers_precision(overrides, precision, channels_last, compile):
    cfg = compose_train(*overrides)
    assert cfg.trainer.precision == cfg.speed.precision == precision
    assert (cfg.speed.channels_last, cfg.speed.compile) == (channels_last, compile)


def test_trainer_bf16_is_the_default_trainer_with_speed_bf16():
    old, new = compose_train("trainer=bf16"), compose_train("speed=bf16")
    assert old.hydra.runtime.choices.speed == "bf16"
    assert OmegaConf.to_container(old.trainer) == OmegaConf.to_container(new.trainer)


@pytest.mark.parametrize("app", ["train", "eval"])
def test_both_apps_read_postprocess_and_metrics_from_their_groups(app):
    cfg = compose_config(app, "postprocess.min_norm=0.1", "metrics.border=4")
    assert cfg.hydra.runtime.choices.postprocess == cfg.hydra.runtime.choices.metrics == "default"
    assert OmegaConf.to_container(cfg.postprocess) == {
        "use_class": True,
        "use_state": True,
        "min_norm": 0.1,
    }
    assert OmegaConf.to_container(cfg.metrics) == {"border": 4}


def test_nuscenes_data_writes_every_key_of_the_synthetic_one_but_the_world():
    nuscenes, synthetic = compose_train("data=nuscenes").data, compose_train().data
    assert set(nuscenes) == set(synthetic) - {"synthetic"}
    assert nuscenes.split == "release" and synthetic.split == "auto"
    assert OmegaConf.to_container(nuscenes.grid) == OmegaConf.to_container(synthetic.grid)


def test_hparams_search_searches_lr_batch_and_loss_weights_with_our_optuna_sweeper():
    cfg = compose_train("hparams_search=optuna")
    assert cfg.hydra.sweeper._target_ == "hydra_plugins.motionnet_optuna.sweeper.OptunaSweeper"
    assert str(cfg.hydra.mode) == "RunMode.MULTIRUN"
    assert set(cfg.hydra.sweeper.params) == {
        "optim.optimizer.lr",
        "data.batch_size",
        "loss.terms.cls.weight",
        "loss.terms.state.weight",
        "loss.terms.motion.weight",
    }
    assert cfg.optimized_metric == "val/err_slow_mean"


# ---------------------------------------------------------------------------------- loggers
def test_logger_nodes_of_the_three_shapes():
    flat = compose_train("logger=mlflow").logger
    assert list(logger_nodes(flat)) == ["logger"]
    csv = compose_train("experiment=smoke", "logger=csv").logger
    # experiment=smoke sets logger.experiment_name, an MLflow setting: unused, not an error
    assert list(logger_nodes(csv)) == ["csv"] and mlflow_logger_node(csv) is None
    many = compose_train("logger=many_loggers").logger
    nodes = logger_nodes(many)
    assert list(nodes) == ["logger", "csv"]
    assert "csv" not in nodes["logger"]  # the MLflow node without the CSV one inside
    assert mlflow_logger_node(many).experiment_name == "motionnet"
    # The template's shape: a mapping of named loggers.
    template = OmegaConf.create({"mlflow": dict(nodes["logger"]), "csv": dict(nodes["csv"])})
    assert list(logger_nodes(template)) == ["mlflow", "csv"]
    assert mlflow_logger_node(template) is not None


def test_a_logger_mapping_with_a_stray_entry_is_refused_by_name():
    bad = OmegaConf.create({"csv": {"_target_": "lightning.pytorch.loggers.CSVLogger"}, "x": 1})
    with pytest.raises(ConfigError, match="logger.x: not a logger"):
        logger_nodes(bad)


def test_csv_only_logs_to_files_and_opens_no_mlflow_run(tmp_path, caplog):
    from lightning.pytorch.loggers import CSVLogger

    cfg = compose_train("logger=csv", f"paths.root_dir={tmp_path}", f"paths.output_dir={tmp_path}")
    with caplog.at_level("INFO"):
        loggers, mlflow = build_loggers(cfg)
    assert mlflow is None and [type(lg) for lg in loggers] == [CSVLogger]
    assert "no MLflow logger" in caplog.text
    assert not (tmp_path / "runs" / "mlflow.db").exists()


def test_many_loggers_puts_mlflow_first_with_the_config_tags(tmp_path):
    from lightning.pytorch.loggers import CSVLogger, MLFlowLogger

    cfg = compose_train(
        "logger=many_loggers",
        "tags=[baseline,lr:high]",
        f"paths.root_dir={tmp_path}",
        f"paths.output_dir={tmp_path}",
    )
    loggers, mlflow = build_loggers(cfg)
    assert [type(lg) for lg in loggers] == [MLFlowLogger, CSVLogger] and mlflow is loggers[0]
    tags = mlflow.experiment.get_run(mlflow.run_id).data.tags
    assert tags["baseline"] == "true" and tags["lr"] == "high"


def test_tensorboard_without_its_package_is_named(monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util,
        "find_spec",
        lambda name, *a: None if name.startswith("tensorboard") else real(name, *a),
    )
    with pytest.raises(ConfigError, match="needs the tensorboard package"):
        validate_job_config(compose_train("logger=tensorboard"))


def test_tracking_uri_from_the_environment_unless_the_config_sets_one(monkeypatch, tmp_path):
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "http://tracking.example:5000")
    assert compose_train().logger.tracking_uri == "http://tracking.example:5000"
    given = compose_train(f"logger.tracking_uri=sqlite:///{tmp_path}/x.db").logger.tracking_uri
    assert given == f"sqlite:///{tmp_path}/x.db"
    assert resolve_tracking_uri(None) == "http://tracking.example:5000"
    monkeypatch.delenv("MLFLOW_TRACKING_URI")
    assert compose_train(f"paths.root_dir={tmp_path}").logger.tracking_uri == (
        f"sqlite:///{tmp_path}/runs/mlflow.db"
    )
    with pytest.raises(ConfigError, match="tracking_uri=null and MLFLOW_TRACKING_URI"):
        validate_job_config(compose_train("logger.tracking_uri=null"))


def test_an_unreachable_tracking_uri_from_the_environment_is_named(monkeypatch):
    from motionnet_pl.tracking.store import TrackingError, check_tracking_uri

    monkeypatch.setenv("MLFLOW_TRACKING_URI", "http://127.0.0.1:9")
    with pytest.raises(TrackingError, match=r"MLFLOW_TRACKING_URI='http://127.0.0.1:9' \(env"):
        check_tracking_uri(resolve_tracking_uri(None), timeout=2)


# --------------------------------------------------------------------- tags, tree, checks
def test_config_tags():
    assert config_tags(["baseline", "lr:high", "note: a b "]) == {
        "baseline": "true",
        "lr": "high",
        "note": "a b",
    }
    assert config_tags(None) == {} and config_tags([]) == {}
    for bad in ("baseline", [":x"], [{"a": 1}]):
        with pytest.raises(ConfigError, match="tags"):
            config_tags(bad)


def test_config_tree_lists_groups_first_and_nests_with_branches():
    cfg = OmegaConf.create({"seed": 1, "model": {"a": 2, "b": {"c": 3}}, "data": {"x": [1, 2]}})
    assert config_tree(cfg) == "\n".join(
        [
            "config",
            "├── data",
            "│   └── x: [1, 2]",
            "├── model",
            "│   ├── a: 2",
            "│   └── b",
            "│       └── c: 3",
            "└── seed: 1",
        ]
    )


def test_the_train_config_is_printed_at_start_unless_switched_off(capsys):
    from motionnet_pl.builders import print_config

    print_config(compose_train("debug=smoke"))
    out = capsys.readouterr().out
    assert out.startswith("config\n├── data") and "max_epochs: 1" in out
    print_config(compose_train("debug=smoke", "print_config=false"))
    assert capsys.readouterr().out == ""


def test_missing_values_and_top_level_keys_are_refused_before_any_run():
    cfg = compose_config("train", "debug=smoke", "ckpt_path=???")
    assert missing_values(cfg) == ["ckpt_path"]
    with pytest.raises(ConfigError, match="config ckpt_path: a value is required"):
        validate_job_config(cfg)
    validate_job_config(cfg, require_values=False)  # a sweep's config: its jobs may set it
    # motionnet-eval: a checkpoint or an MLflow run (check_eval_source), one of them.
    with pytest.raises(ConfigError, match="config ckpt_path: a value is required"):
        validate_job_config(compose_config("eval", "debug=smoke"))
    both = compose_config("eval", "debug=smoke", "ckpt_path=a.ckpt", "run_id=abc")
    with pytest.raises(ConfigError, match="ckpt_path=a.ckpt and run_id=abc: give one of them"):
        validate_job_config(both)
    with pytest.raises(ConfigError, match="seed='abc': expected an integer"):
        validate_job_config(compose_train("seed=abc"))
    with pytest.raises(ConfigError, match="data.num_frames=9"):
        validate_job_config(compose_train("data.num_frames=9"))


def test_a_wrong_optimized_metric_names_the_available_keys():
    results = {"val/loss": 0.5, "test/oa": 0.9, "table": "| ... |"}
    assert optimized_value(results, "val/loss") == 0.5
    assert optimized_value(results, None) is None
    with pytest.raises(ConfigError, match=r"'val/los'.*available: test/oa, val/loss$"):
        optimized_value(results, "val/los")
