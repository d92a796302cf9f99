"""Shared pieces of the fault suite: running the apps as subprocesses on the smoke data."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

BIN = Path(sys.executable).parent
CONF = Path(__file__).resolve().parents[2] / "conf"


def app_env(home: Path) -> dict[str, str]:
    return {**os.environ, "MOTIONNET_HOME": str(home), "PYTHONUNBUFFERED": "1"}


def fast_overrides(data_dir: Path) -> list[str]:
    """Smoke settings without the slow extras (test loop, figures, model export)."""
    out = [
        "experiment=smoke",
        f"paths.data_dir={data_dir}",
        "test=false",
        "baseline_static=false",
        "++log_mlflow_model=false",
        "trainer.limit_val_batches=1",
    ]
    if "bev_figures:" in (CONF / "callbacks" / "default.yaml").read_text():
        out.append("~callbacks.bev_figures")
    return out


def run_app(app: str, home: Path, *overrides: str, timeout: int = 300):
    return subprocess.run(
        [str(BIN / app), *overrides],
        capture_output=True,
        text=True,
        env=app_env(home),
        timeout=timeout,
    )


@pytest.fixture(scope="session")
def smoke_data(tmp_path_factory) -> Path:
    """A data folder holding the smoke world and its cache (built by one short run)."""
    home = tmp_path_factory.mktemp("fault_data_home")
    data_dir = home / "data_cache"
    proc = run_app(
        "motionnet-train",
        home,
        *fast_overrides(data_dir),
        "~logger",
        "trainer.max_epochs=1",
        "trainer.limit_train_batches=1",
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return data_dir
