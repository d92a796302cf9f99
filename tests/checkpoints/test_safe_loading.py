"""Nothing unsafe is loaded: pickled code in a checkpoint is refused without running it."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import torch

from motionnet_pl.checkpoints.loader import CheckpointError, load_weights
from motionnet_pl.checkpoints.official import (
    OfficialCheckpointError,
    load_official_checkpoint,
)
from tests.helpers import evil_checkpoint as _evil

ROOT = Path(__file__).resolve().parents[2]


def test_the_payload_is_real(tmp_path):
    marker = tmp_path / "ran.txt"
    torch.load(_evil(tmp_path / "e.ckpt", marker), weights_only=False)
    assert marker.read_text() == "ran"  # so the refusals below are meaningful


def test_load_weights_refuses_without_running_it(tmp_path):
    from torch import nn

    marker = tmp_path / "ran.txt"
    with pytest.raises(CheckpointError, match="not a readable weights-only checkpoint"):
        load_weights(nn.Linear(1, 1), _evil(tmp_path / "e.ckpt", marker))
    assert not marker.exists()


def test_load_official_checkpoint_refuses_without_running_it(tmp_path):
    marker = tmp_path / "ran.txt"
    with pytest.raises(OfficialCheckpointError, match="refused"):
        load_official_checkpoint(_evil(tmp_path / "e.pth", marker, official=True))
    assert not marker.exists()


def test_eval_app_refuses_without_running_it(monkeypatch, capsys, tmp_path):
    from motionnet_pl import eval as eval_app
    from tests.helpers import run_main

    marker = tmp_path / "ran.txt"
    path = _evil(tmp_path / "e.ckpt", marker)
    argv = ["motionnet-eval", "experiment=smoke", f"ckpt_path={path}", "~logger"]
    code, _, err = run_main(monkeypatch, capsys, eval_app.main, argv, home=tmp_path / "home")
    assert code == 2
    assert "not a readable weights-only checkpoint" in err
    assert not marker.exists()


def _sources() -> list[Path]:
    return [p for d in ("src", "scripts", "plugins") for p in (ROOT / d).rglob("*.py")]


def test_no_pickle_loading_anywhere_in_the_code():
    calls = 0
    for path in _sources():
        # Code only: comments may quote what the loaders refuse.
        text = "\n".join(line.split("#", 1)[0] for line in path.read_text().splitlines())
        for m in re.finditer(r"\bnp\.load\(([^)]*)\)", text):
            calls += 1
            assert "allow_pickle=False" in m.group(1), f"{path}: {m.group(0)}"
        for m in re.finditer(r"\btorch\.load\(([^)]*)\)", text):
            calls += 1
            assert "weights_only=True" in m.group(1), f"{path}: {m.group(0)}"
        assert "allow_pickle=True" not in text, path
        assert "weights_only=False" not in text, path
        assert not re.search(r"\bpickle\.loads?\(|\byaml\.(unsafe_)?load\(", text), path
        for m in re.finditer(r"\.(fit|validate|test)\([^)]*ckpt_path=[^)]*\)", text, re.S):
            assert "weights_only=True" in m.group(0), f"{path}: {m.group(0)}"
    assert calls >= 3  # the cache reader and both checkpoint readers were seen


def test_mlflow_server_examples_bind_to_loopback():
    docs = (
        [ROOT / "README.md", *(ROOT / "docs").rglob("*.md")]
        if (ROOT / "docs").exists()
        else [ROOT / "README.md"]
    )
    commands = [
        line
        for doc in docs
        for line in doc.read_text().splitlines()
        if re.search(r"\bmlflow (ui|server)\b", line)
    ]
    assert commands
    for line in commands:
        assert "--host 127.0.0.1" in line, line
