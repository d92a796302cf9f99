"""Helpers shared by test modules: composing configs, running the apps, small batches."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import torch
from torch import nn

from motionnet_pl.config.compose import CONF_DIR, compose_config

BIN = Path(sys.executable).parent
CONF = Path(CONF_DIR)


def compose_train(*overrides: str):
    """The composed ``train`` config, set as the current HydraConfig (``compose_config``)."""
    return compose_config("train", *overrides)


def app_env(home: Path) -> dict[str, str]:
    """The environment of an app run whose project home (runs, data, MLflow store) is ``home``."""
    return {**os.environ, "MOTIONNET_HOME": str(home), "PYTHONUNBUFFERED": "1"}


def run_app(
    app: str, home: Path, *overrides: str, timeout: int = 600
) -> subprocess.CompletedProcess:
    """Run the console script ``app`` with ``overrides`` in project home ``home``."""
    return subprocess.run(
        [str(BIN / app), *overrides],
        capture_output=True,
        text=True,
        env=app_env(home),
        timeout=timeout,
    )


def run_main(monkeypatch, capsys, main, argv: list[str], home: Path | None = None):
    """Run a console script's ``main()`` in this process with ``sys.argv = argv`` (and
    ``MOTIONNET_HOME=home``): ``(exit status, stdout, stderr)``. Cheaper than ``run_app`` for
    what an app refuses."""
    monkeypatch.setattr(sys, "argv", argv)
    if home is not None:
        monkeypatch.setenv("MOTIONNET_HOME", str(home))
    try:
        result = main()
        code = result if isinstance(result, int) else 0
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    captured = capsys.readouterr()
    return code, captured.out, captured.err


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


def smoke_world_overrides(home: Path) -> list[str]:
    """Overrides that point any experiment at the smoke home's world and its settings (3 scenes
    of 3.5 s, the 64 x 64 crop, a border that leaves cells), so no other world is generated."""
    return [
        f"data.root={home}/data_cache/synthetic/world_v3_s0_n3",
        "data.synthetic.num_scenes=3",
        "data.synthetic.duration_s=3.5",
        "data.grid.x_range=[-8.0,8.0]",
        "data.grid.y_range=[-8.0,8.0]",
        "metrics.border=2",
    ]


def mlflow_runs(home: Path, experiment: str):
    """``(client, runs of experiment oldest first)`` of the SQLite store under ``home``."""
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=f"sqlite:///{home}/runs/mlflow.db")
    exp = client.get_experiment_by_name(experiment)
    assert exp is not None, f"no MLflow experiment {experiment!r}"
    return client, client.search_runs([exp.experiment_id], order_by=["attributes.start_time ASC"])


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on (bound, then released)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def random_bev(
    batch: int = 1,
    frames: int = 5,
    height: int = 13,
    size: int = 32,
    width: int | None = None,
    density: float = 0.05,
    seed: int = 0,
) -> torch.Tensor:
    """A random occupancy ``bev [batch, frames, height, size, width or size]`` (float 0 / 1):
    each voxel set with probability ``density``; the same ``seed`` gives the same voxels."""
    gen = torch.Generator().manual_seed(seed)
    shape = (batch, frames, height, size, size if width is None else width)
    return (torch.rand(shape, generator=gen) < density).float()


def random_points(
    n: int,
    seed: int = 0,
    half_extent: float = 5.0,
    z_range: tuple[float, float] | None = None,
    columns: int = 3,
) -> np.ndarray:
    """float32 ``[n, columns]`` points: x, y uniform in ``[-half_extent, half_extent]`` metres,
    z in ``z_range`` (default the same as x, y), further columns (intensity ...) uniform in
    the same range as x; the same ``seed`` gives the same points."""
    rng = np.random.default_rng(seed)
    points = rng.uniform(-half_extent, half_extent, (n, columns))
    if z_range is not None:
        points[:, 2] = rng.uniform(*z_range, n)
    return points.astype(np.float32)


def tiny_batch(b: int = 2, t: int = 5, z: int = 13, h: int = 16, w: int = 16) -> dict:
    """A batch with one moving 4 x 4 vehicle (0.05 m per sweep along x) on background."""
    cat = torch.zeros(b, 5, h, w)
    cat[:, 0] = 1.0
    cat[:, 0, 4:8, 4:8] = 0.0
    cat[:, 1, 4:8, 4:8] = 1.0
    disp = torch.zeros(b, 20, 2, h, w)
    steps = torch.arange(1, 21, dtype=torch.float32) * 0.05
    disp[:, :, 0, 4:8, 4:8] = steps[None, :, None, None]
    state = torch.zeros(b, h, w, dtype=torch.int64)
    state[:, 4:8, 4:8] = 1
    return {
        "bev": random_bev(b, t, z, h, w, density=0.1),
        "disp": disp,
        "valid": torch.ones(b, 20, h, w, dtype=torch.bool),
        "cat": cat,
        "non_empty": torch.ones(b, h, w, dtype=torch.bool),
        "instance": torch.zeros(b, h, w, dtype=torch.int64),
        "state": state,
        "clip_id": [f"c{i}" for i in range(b)],
    }


def randomise_batchnorm(model: nn.Module) -> nn.Module:
    """``model`` in eval mode with random BatchNorm statistics and affines (so folding matters),
    drawn from torch's global generator."""
    for m in model.modules():
        if isinstance(m, nn.modules.batchnorm._BatchNorm):
            m.running_mean.uniform_(-0.2, 0.2)
            m.running_var.uniform_(0.5, 2.0)
            m.weight.data.uniform_(0.5, 1.5)
            m.bias.data.uniform_(-0.1, 0.1)
    return model.eval()


def random_bn_model(seed: int = 0) -> nn.Module:
    """The release network with random BatchNorm statistics and affines (so folding matters)."""
    from motionnet_pl.checkpoints.official import build_official_architecture

    torch.manual_seed(seed)
    return randomise_batchnorm(build_official_architecture())


class Payload:
    """Unpickling this object calls ``exec``, which writes ``marker``."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (exec, (f"open({str(self.marker)!r}, 'w').write('ran')",))


def evil_checkpoint(path: Path, marker: Path, official: bool = False) -> Path:
    """A checkpoint whose unpickling (not weights-only) runs code that writes ``marker``."""
    key = "model_state_dict" if official else "state_dict"
    torch.save({key: {"w": torch.zeros(1)}, "extra": Payload(marker)}, path)
    return path
