"""Every command that README.md and docs/*.md show in a ``bash`` block is run here, so none can
rot: the Hydra apps' commands are composed and validated as their jobs would be (a multirun:
its sweep checks, then its first job), the argparse tools' commands are parsed by their own
parsers, ``make`` targets exist, ``mlflow`` commands parse with mlflow's CLI. The cheap ones are
executed (slow test). The README's Python loss term is executed and its command composed.
"""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
import types
from pathlib import Path

import pytest
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.override_parser.types import IntervalSweep

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
HYDRA_APPS = {"motionnet-train": "train", "motionnet-eval": "eval"}


def blocks(text: str, lang: str) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", text, flags=re.S)


def commands(path: Path) -> list[list[str]]:
    """The shell commands of a Markdown file's ``bash`` blocks, as argument lists."""
    out = []
    for block in blocks(path.read_text(), "bash"):
        for line in block.replace("\\\n", " ").splitlines():
            args = shlex.split(line, comments=True)
            if args:
                out.append(args)
    return out


ALL = [(p.relative_to(ROOT).as_posix(), args) for p in DOCS for args in commands(p)]


def split_env(args: list[str]) -> tuple[dict[str, str], list[str]]:
    """``VAR=value cmd ...`` -> ({VAR: value}, [cmd, ...])."""
    env = {}
    while args and re.fullmatch(r"[A-Z_]+=.*", args[0]):
        name, _, value = args[0].partition("=")
        env[name] = value
        args = args[1:]
    return env, args


def first_job(overrides: list[str], swept: dict) -> list[str]:
    """The overrides of a sweep's first job: each swept key at its first value."""
    parser = OverridesParser.create()
    out = []
    for text in [*(f"{k}={v}" for k, v in swept.items()), *overrides]:
        o = parser.parse_overrides([text])[0]
        if o.is_sweep_override():
            value = o.value()
            first = value.start if isinstance(value, IntervalSweep) else next(o.sweep_iterator())
            text = f"{o.get_key_element()}={first}"
        out.append(text)
    return out


def check_hydra_app(app: str, args: list[str]) -> None:
    from omegaconf import OmegaConf

    from motionnet_pl.apps import _compose_as_hydra, check_sweep
    from motionnet_pl.builders import validate_job_config
    from motionnet_pl.config.compose import compose_config

    multirun = args[:1] in (["-m"], ["--multirun"])
    overrides = args[1:] if multirun else args
    master = _compose_as_hydra(app, overrides)
    if multirun or str(master.hydra.mode) == "RunMode.MULTIRUN":
        check_sweep(master)
        params = master.hydra.sweeper.get("params")
        swept = OmegaConf.to_container(params) if OmegaConf.is_config(params) else {}
        overrides = first_job(overrides, swept)
    validate_job_config(compose_config(app, *overrides))


def check_argparse_tool(tool: str, args: list[str]) -> None:
    from motionnet_pl.data import cli
    from motionnet_pl.deploy import export, predict
    from motionnet_pl.tracking import report
    from motionnet_pl.vis import cli as vis

    parsers = {
        "motionnet-data": cli._parser,
        "motionnet-export": export.build_parser,
        "motionnet-predict": predict.build_parser,
        "motionnet-report": report.build_parser,
        "motionnet-vis": vis.build_parser,
    }
    parsers[tool]().parse_args(args)


def check_other(args: list[str]) -> None:
    prog = args[0]
    if prog == "make":
        proc = subprocess.run(["make", "-n", *args[1:]], cwd=ROOT, capture_output=True)
        assert proc.returncode == 0, proc.stderr
    elif prog == "mlflow":
        import click
        from mlflow.cli import cli

        command = cli.get_command(click.Context(cli), args[1])  # `ui` is an alias of `server`
        command.make_context(args[1], args[2:])
    elif prog == "pip" and args[1:3] == ["install", "-e"]:
        assert (ROOT / args[3] / "pyproject.toml").is_file(), args
    else:
        raise AssertionError(f"no check for the documented command {shlex.join(args)}")


@pytest.fixture
def readme_env(monkeypatch, tmp_path):
    """Where the commands look for things: an empty home, the README's loss term importable
    as ``my_pkg.losses``, no connection to the tracking servers the commands name."""
    monkeypatch.setenv("MOTIONNET_HOME", str(tmp_path))
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    monkeypatch.chdir(tmp_path)
    (code,) = [b for b in blocks((ROOT / "README.md").read_text(), "python") if "LossTerm" in b]
    pkg, mod = types.ModuleType("my_pkg"), types.ModuleType("my_pkg.losses")
    exec(compile(code, "README.md", "exec"), mod.__dict__)
    pkg.losses = mod
    monkeypatch.setitem(sys.modules, "my_pkg", pkg)
    monkeypatch.setitem(sys.modules, "my_pkg.losses", mod)
    # Cluster commands name tracking servers that do not exist here: compose, do not connect.
    import motionnet_pl.apps

    monkeypatch.setattr(motionnet_pl.apps, "check_tracking_uri", lambda uri: None)
    return tmp_path


def test_the_readme_and_docs_show_commands():
    assert len(ALL) >= 30
    assert sum(1 for _, a in ALL if split_env(a)[1][0] in HYDRA_APPS) >= 20


@pytest.mark.parametrize(("doc", "args"), ALL, ids=[f"{d}:{shlex.join(a)[:60]}" for d, a in ALL])
def test_every_documented_command_composes_or_parses(readme_env, monkeypatch, doc, args):
    env, args = split_env(args)
    for name, value in env.items():
        monkeypatch.setenv(name, value)
    prog = args[0]
    if "model/backbone=example_tiny" in args:
        run_in_subprocess_with_the_example_backbone(args)
    elif prog in HYDRA_APPS:
        check_hydra_app(HYDRA_APPS[prog], args[1:])
    elif prog.startswith("motionnet-"):
        check_argparse_tool(prog, args[1:])
    else:
        check_other(args)


def run_in_subprocess_with_the_example_backbone(args: list[str]) -> None:
    """Its SearchPathPlugin must be importable when Hydra first scans for plugins: a fresh
    interpreter, as after ``pip install -e plugins/example_backbone`` (``--cfg job``)."""
    import os

    path = [ROOT / "src", ROOT / "plugins", ROOT / "plugins" / "example_backbone"]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(map(str, path))}
    bin_dir = Path(sys.executable).parent
    proc = subprocess.run(
        [str(bin_dir / args[0]), *args[1:], "--cfg", "job"],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "motionnet_example_backbone" in proc.stdout


# The cheap commands, executed as written (in a fresh home).
# (`hparams_search=optuna debug=smoke hydra.sweeper.n_trials=4` runs in test_optuna_sweeper.py.)
EXECUTED = ["motionnet-train experiment=paper_table1 debug=smoke"]


@pytest.mark.slow  # one smoke run end to end
@pytest.mark.parametrize("command", EXECUTED)
def test_the_cheap_commands_run_as_written(tmp_path, command):
    from tests.helpers import run_app

    assert any(shlex.join(a) == command for _, a in ALL), f"not in README: {command}"
    args = shlex.split(command)
    proc = run_app(args[0], tmp_path, *args[1:])
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "| Static Model |" in proc.stdout and "| MotionNet |" in proc.stdout
