"""Every console script: bad input is one line ``error: ...`` and exit 2, no traceback; argparse
tools show their defaults in --help. The Hydra apps run in-process here (fast): each case is
refused by validation before any run is opened or file written."""

from __future__ import annotations

import importlib
import re
import sys
from pathlib import Path

import pytest

from motionnet_pl import eval as eval_app
from motionnet_pl import train
from motionnet_pl.data import cli as data_cli
from motionnet_pl.deploy import export, predict
from motionnet_pl.errors import friendly_errors, one_line
from motionnet_pl.tracking import report
from motionnet_pl.vis import cli as vis
from tests.helpers import run_main

PYPROJECT = Path(__file__).resolve().parents[1] / "pyproject.toml"
HYDRA_APPS = {"motionnet-train": "train", "motionnet-eval": "eval"}  # script -> config name


def test_every_console_script_goes_through_the_one_wrapper_of_its_kind(monkeypatch):
    """A Hydra app's main() is ``apps.run_hydra_app`` of its config; every other script's
    entry point is wrapped by ``errors.friendly_errors`` (its wrapper's code object)."""
    section = PYPROJECT.read_text().split("[project.scripts]\n", 1)[1].split("\n[", 1)[0]
    scripts = dict(re.findall(r'^([\w-]+) = "([\w.:]+)"$', section, flags=re.M))
    assert set(HYDRA_APPS) < set(scripts)
    wrapper = friendly_errors(lambda: 0).__code__
    ran: list[str] = []
    for script, target in scripts.items():
        module_name, name = target.split(":")
        module = importlib.import_module(module_name)
        if script not in HYDRA_APPS:
            assert getattr(module, name).__code__ is wrapper, f"{script}: not friendly_errors"
            continue
        monkeypatch.setattr(module, "run_hydra_app", lambda task, config: ran.append(config))
        getattr(module, name)()
        assert ran.pop() == HYDRA_APPS[script], f"{script}: main() is not run_hydra_app"


@pytest.mark.parametrize(
    ("app", "args", "message"),
    [
        ("eval", ["debug=smoke"], "error: config ckpt_path: a value is required"),
        ("train", ["debug=smoke", "seed=abc"], "error: config seed='abc': expected an integer"),
        ("train", ["logger.tracking_uri=null"], "tracking_uri=null and MLFLOW_TRACKING_URI"),
        ("train", ["debug=nope"], "Could not find 'debug/nope'; Available options in 'debug'"),
        ("train", ["hparams_search=nope"], "Could not find 'hparams_search/nope'"),
        ("train", ["trainer.max_epoch=3"], "Could not override 'trainer.max_epoch'"),
        ("train", ["--cfg", "job", "data.num_frames=9"], "data.num_frames=9: expected a value"),
        (
            "train",
            ["-m", "hydra/launcher=ray_cluster", "seed=1,2"],
            "hydra/launcher=ray_cluster: cannot import hydra_plugins.hydra_ray_launcher",
        ),
        (
            "train",
            ["hparams_search=optuna", "optim.optimizer.lrr=choice(1,2)"],
            "hydra.sweeper.params.optim.optimizer.lrr: no such config key",
        ),
        (
            "train",
            ["hparams_search=optuna", "optimized_metric=null"],
            "optimized_metric=null: an Optuna search needs",
        ),
    ],
    ids=[
        "eval-no-ckpt",
        "seed",
        "uri-null",
        "debug",
        "search",
        "key",
        "cfg-job",
        "launcher",
        "search-key",
        "metric-null",
    ],
)
def test_hydra_apps_refuse_bad_input_in_one_line(monkeypatch, capsys, tmp_path, app, args, message):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    monkeypatch.setenv("MOTIONNET_HOME", str(tmp_path))
    main = {"train": train.main, "eval": eval_app.main}[app]
    code, _, err = run_main(monkeypatch, capsys, main, [f"motionnet-{app}", *args])
    assert code == 2
    assert message in err
    assert err.startswith("error: ") and err.count("\n") == 1 and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []  # nothing written, no MLflow store opened


@pytest.mark.parametrize(
    ("main", "argv", "message"),
    [
        (export.main, ["--ckpt", "/nope.ckpt", "--out", "x.onnx"], "checkpoint not found"),
        (export.main, ["--out", "x.onnx"], "one of the arguments --ckpt --random-init"),
        (predict.main, ["--root", "/nope", "--random-init", "--out", "o"], "/nope does not exist"),
        (predict.main, ["--root", "r", "--random-init", "--out", "o", "--every", "0"], "--every"),
        (vis.main, ["--cache", "/nope", "--out", "x.gif"], "no cache at /nope"),
        (data_cli.main, ["info", "--cache", "/nope"], "no cache at /nope"),
        (data_cli.main, ["bogus"], "invalid choice: 'bogus'"),
        (report.main, ["--out", "r"], "the following arguments are required: --tracking-uri"),
        (report.main, ["--tracking-uri", "sqlite:///no.db", "--out", "r"], "--experiment NAME"),
    ],
    ids=[
        "export-ckpt",
        "export-args",
        "predict-root",
        "predict-every",
        "vis",
        "data",
        "data-cmd",
        "report-args",
        "report-which",
    ],
)
def test_argparse_tools_refuse_bad_input_in_one_line(
    capsys, tmp_path, monkeypatch, main, argv, message
):
    monkeypatch.chdir(tmp_path)
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2 and message in err
    assert "error: " in err and err.count("\n") == 1 and "Traceback" not in err


@pytest.mark.parametrize(
    ("parser", "default"),
    [
        (export.build_parser, "(default: 256)"),
        (predict.build_parser, "(default: auto)"),
        (data_cli._parser, "motionnet-data"),
    ],
)
def test_help_shows_the_defaults(parser, default):
    assert default in parser().format_help()


def test_help_of_a_subcommand_and_vis_show_defaults(capsys):
    for main, argv in ((data_cli.main, ["synth", "--help"]), (vis.main, ["--help"])):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "(default: 10)" in out  # synth --scenes
    assert "(default: test)" in out  # vis --split


def test_an_unreachable_store_from_the_environment_is_named_before_a_sweep_starts(
    monkeypatch, capsys, tmp_path
):
    monkeypatch.setenv("MOTIONNET_HOME", str(tmp_path))
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "http://127.0.0.1:9")
    code, _, err = run_main(monkeypatch, capsys, train.main, ["motionnet-train", "-m", "seed=1,2"])
    assert code == 2
    assert err.startswith("error: MLFLOW_TRACKING_URI='http://127.0.0.1:9' (environment) cannot")
    assert list(tmp_path.iterdir()) == []


def test_hydra_shell_completion_as_the_readme_shows_it(monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["motionnet-train", "-sc", "install=bash"])
    train.main()
    assert "complete -o nospace -o default -F hydra_bash_completion motionnet-train" in (
        capsys.readouterr().out
    )


def test_one_line_keeps_the_message_and_drops_hydras_extra_lines():
    err = ValueError(
        "Could not override 'a'.\nTo append use +a=1\n    full_key: a\n    object_type=dict"
    )
    assert one_line(err) == "Could not override 'a'.; To append use +a=1"


def test_a_traceback_free_line_from_the_installed_script(tmp_path):
    """The console script itself (not only main()): stderr is the one line."""
    from tests.helpers import run_app

    proc = run_app("motionnet-eval", tmp_path, "debug=smoke")
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "error: config ckpt_path: a value is required (give ckpt_path=..., or run_id=... for "
        "an MLflow run)"
    ]
